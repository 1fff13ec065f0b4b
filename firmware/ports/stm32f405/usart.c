/* STM32F4 USART, register level (RM0090, USART registers): polled 8N1, TX and RX. The base address
 * (USART1, 0x40011000) comes from board.mk. On a real part the APB2 clock and the pins (PA9/PA10,
 * AF7) must be enabled first: RCC_APB2ENR.USART1EN and RCC_AHB1ENR.GPIOAEN, then MODER/AFRH; qemu's
 * netduinoplus2 needs neither, but the writes are harmless there. */
#include <stdint.h>

#include "cortex_m.h"
#include "sp_port.h"

#define USART_SR (*(volatile uint32_t *)(SP_USART_BASE + 0x00u))
#define USART_DR (*(volatile uint32_t *)(SP_USART_BASE + 0x04u))
#define USART_BRR (*(volatile uint32_t *)(SP_USART_BASE + 0x08u))
#define USART_CR1 (*(volatile uint32_t *)(SP_USART_BASE + 0x0Cu))
#define USART_SR_RXNE (1u << 5)
#define USART_SR_TXE (1u << 7)
#define USART_CR1_UE (1u << 13)
#define USART_CR1_TE (1u << 3)
#define USART_CR1_RE (1u << 2)

#define RCC_AHB1ENR (*(volatile uint32_t *)0x40023830u)
#define RCC_APB2ENR (*(volatile uint32_t *)0x40023844u)
#define GPIOA_MODER (*(volatile uint32_t *)0x40020000u)
#define GPIOA_AFRH (*(volatile uint32_t *)0x40020024u)

/* APB2 at 84 MHz (SYSCLK 168 MHz / 2): 115200 baud = 84e6 / (16 * 45.5625): mantissa 45, fraction 9 */
#define USART_BRR_115200 ((45u << 4) | 9u)

void sp_board_uart_init(void) {
    RCC_AHB1ENR |= 1u << 0;  /* GPIOA */
    RCC_APB2ENR |= 1u << 4;  /* USART1 */
    GPIOA_MODER = (GPIOA_MODER & ~(0xFu << 18)) | (0xAu << 18);  /* PA9, PA10: alternate function */
    GPIOA_AFRH = (GPIOA_AFRH & ~(0xFFu << 4)) | (0x77u << 4);     /* AF7 = USART1 */
    USART_BRR = USART_BRR_115200;
    USART_CR1 = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE;
}

int sp_port_read(uint8_t *buf, int max) {
    int n = 0;
    while (n < max && (USART_SR & USART_SR_RXNE)) buf[n++] = (uint8_t)USART_DR;
    return n;
}

int sp_port_wait_input(uint32_t timeout_ms) {
    const uint32_t t0 = sp_port_cycles(), span = timeout_ms * SP_PORT_CYCLES_PER_MS;
    while (!(USART_SR & USART_SR_RXNE)) {
        if (sp_port_cycles() - t0 >= span) return 0;
    }
    return 1;
}

void sp_port_write(const uint8_t *buf, int n) {
    for (int i = 0; i < n; i++) {
        while (!(USART_SR & USART_SR_TXE)) {
        }
        USART_DR = buf[i];
    }
}
