/* STM32F4 USART, register level (RM0090, USART registers): polled 8N1, TX and RX. The base address
 * (USART1, 0x40011000) comes from board.mk. On a real part the APB2 clock and the pins (PA9/PA10,
 * AF7) must be enabled first: RCC_APB2ENR.USART1EN and RCC_AHB1ENR.GPIOAEN, then MODER/AFRH; qemu's
 * netduinoplus2 needs neither, but the writes are harmless there.
 *
 * The wait for input sleeps in WFI (as ports/cortex-m/uart_cmsdk.c, which says why: a guest that
 * busy-polls the status register under qemu without -icount starves qemu's I/O thread and the host
 * on a small machine). The wake-ups are USART1's RXNE interrupt (IRQ 37, enabled in the NVIC only
 * while PRIMASK is set around WFI and cleared before it is released, so no handler is needed) and
 * SysTick's wrap (every SP_SYSTICK_PERIOD cycles, 99.9 ms at 168 MHz). So a wait with a deadline
 * sleeps only while the deadline is more than one SysTick period away and polls the last stretch,
 * which keeps ISO-TP's STmin (<= 127 ms) and N_Bs/N_Cr exact; an idle device (no timer due: the
 * device loop passes SP_PORT_WAIT_NO_DEADLINE, board.mk) sleeps until input or the wrap.
 *
 * Not TIM2, which would end the sleep at the deadline on the part: qemu 7.2's STM32F2xx timer model
 * arms its alarm at the current time plus the absolute hit time (stm32f2xx_timer_set_alarm:
 * timer_mod(now + hit_time), hit_time counted from the start of the virtual clock), so its update
 * interrupt comes later by the uptime and stops ending the sleep a few seconds after reset. A
 * shorter SysTick period as a tick was measured too: the cycle counter then depends on every wrap
 * interrupt being taken, and under load qemu missed some (docs/protocol.md section 7). */
#include <stdint.h>

#include "cortex_m.h"
#include "sp_port.h"

#define USART_SR         (*(volatile uint32_t *)(SP_USART_BASE + 0x00u))
#define USART_DR         (*(volatile uint32_t *)(SP_USART_BASE + 0x04u))
#define USART_BRR        (*(volatile uint32_t *)(SP_USART_BASE + 0x08u))
#define USART_CR1        (*(volatile uint32_t *)(SP_USART_BASE + 0x0Cu))
#define USART_SR_RXNE    (1u << 5)
#define USART_SR_TXE     (1u << 7)
#define USART_CR1_UE     (1u << 13)
#define USART_CR1_TE     (1u << 3)
#define USART_CR1_RE     (1u << 2)
#define USART_CR1_RXNEIE (1u << 5)

#define NVIC_ISER1     (*(volatile uint32_t *)0xE000E104u)
#define NVIC_ICER1     (*(volatile uint32_t *)0xE000E184u)
#define NVIC_ICPR1     (*(volatile uint32_t *)0xE000E284u)
#define IRQ_USART1_BIT (1u << (37 - 32)) /* IRQ 37: ISER1 */

#define RCC_AHB1ENR (*(volatile uint32_t *)0x40023830u)
#define RCC_APB2ENR (*(volatile uint32_t *)0x40023844u)
#define GPIOA_MODER (*(volatile uint32_t *)0x40020000u)
#define GPIOA_AFRH  (*(volatile uint32_t *)0x40020024u)

/* APB2 at 84 MHz (SYSCLK 168 MHz / 2): 115200 baud = 84e6 / (16 * 45.5625): mantissa 45, fraction 9 */
#define USART_BRR_115200 ((45u << 4) | 9u)

void sp_board_uart_init(void)
{
    RCC_AHB1ENR |= 1u << 0;                                     /* GPIOA */
    RCC_APB2ENR |= 1u << 4;                                     /* USART1 */
    GPIOA_MODER = (GPIOA_MODER & ~(0xFu << 18)) | (0xAu << 18); /* PA9, PA10: alternate function */
    GPIOA_AFRH = (GPIOA_AFRH & ~(0xFFu << 4)) | (0x77u << 4);   /* AF7 = USART1 */
    USART_BRR = USART_BRR_115200;
    USART_CR1 = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;
}

int sp_port_read(uint8_t *buf, int max)
{
    int n = 0;
    while (n < max && (USART_SR & USART_SR_RXNE)) buf[n++] = (uint8_t)USART_DR;
    return n;
}

/* Between two polls of a deadline's last stretch: 2 x 8000 instructions, about 0.1 ms on the part.
 * Under qemu every read of a device register takes qemu's global lock, which its I/O thread needs
 * to send what the UART wrote: polled back to back, frames left in bursts (CF gaps of 0 ms at
 * STmin 1, docs/protocol.md section 7). */
#define POLL_PAUSE_LOOPS 8000u

/* Halt until a byte is in DR or SysTick wraps (see the top of the file). */
static void sleep_until_input_or_wrap(void)
{
    __asm volatile("cpsid i" ::: "memory");
    NVIC_ICPR1 = IRQ_USART1_BIT;
    NVIC_ISER1 = IRQ_USART1_BIT;
    /* a byte that came after the caller's check holds the USART line high: WFI returns at once */
    if (!(USART_SR & USART_SR_RXNE)) __asm volatile("dsb\n wfi" ::: "memory");
    NVIC_ICER1 = IRQ_USART1_BIT;
    NVIC_ICPR1 = IRQ_USART1_BIT;
    __asm volatile("cpsie i\n isb" ::: "memory"); /* SysTick_Handler runs here if it woke us */
}

int sp_port_wait_input(uint32_t timeout_ms)
{
    if (timeout_ms == SP_PORT_WAIT_NO_DEADLINE) {
        if (!(USART_SR & USART_SR_RXNE)) sleep_until_input_or_wrap();
        return (USART_SR & USART_SR_RXNE) ? 1 : 0;
    }
    const uint32_t t0 = sp_port_cycles(), span = timeout_ms * SP_PORT_CYCLES_PER_MS;
    while (!(USART_SR & USART_SR_RXNE)) {
        const uint32_t spent = sp_port_cycles() - t0;
        if (spent >= span) return 0;
        if (span - spent > SP_SYSTICK_PERIOD) {
            sleep_until_input_or_wrap();
        } else {
            sp_port_known_loop(POLL_PAUSE_LOOPS); /* poll, see the top; the pause spares qemu's I/O */
        }
    }
    return 1;
}

void sp_port_write(const uint8_t *buf, int n)
{
    for (int i = 0; i < n; i++) {
        while (!(USART_SR & USART_SR_TXE)) {}
        USART_DR = buf[i];
    }
}
