/* nRF51822 port (nRF51 Series Reference Manual v3.0): UART0 polled (8N1, 115200 baud), TIMER0 as a
 * free-running 32-bit counter at 16 MHz (PRESCALER 0) for sp_port_cycles, read through a capture
 * task. Under qemu -M microbit the timer advances with virtual time, so with -icount its ticks are
 * proportional to instructions as SysTick's are on the other boards. */
#include <stdint.h>

#include "sp_port.h"

#define REG(addr) (*(volatile uint32_t *)(addr))

#define UART0            0x40002000u
#define UART_STARTRX     REG(UART0 + 0x000u)
#define UART_STARTTX     REG(UART0 + 0x008u)
#define UART_RXDRDY      REG(UART0 + 0x108u)
#define UART_TXDRDY      REG(UART0 + 0x11Cu)
#define UART_ENABLE      REG(UART0 + 0x500u)
#define UART_PSELTXD     REG(UART0 + 0x50Cu)
#define UART_PSELRXD     REG(UART0 + 0x514u)
#define UART_RXD         REG(UART0 + 0x518u)
#define UART_TXD         REG(UART0 + 0x51Cu)
#define UART_BAUDRATE    REG(UART0 + 0x524u)
#define UART_BAUD_115200 0x01D7E000u
#define UART_PIN_TX      24u /* the micro:bit's interface-chip UART pins */
#define UART_PIN_RX      25u

#define TIMER0          0x40008000u
#define TIMER_START     REG(TIMER0 + 0x000u)
#define TIMER_CLEAR     REG(TIMER0 + 0x00Cu)
#define TIMER_CAPTURE0  REG(TIMER0 + 0x040u)
#define TIMER_MODE      REG(TIMER0 + 0x504u)
#define TIMER_BITMODE   REG(TIMER0 + 0x508u)
#define TIMER_PRESCALER REG(TIMER0 + 0x510u)
#define TIMER_CC0       REG(TIMER0 + 0x540u)

void sp_port_init(void)
{
    UART_PSELTXD = UART_PIN_TX;
    UART_PSELRXD = UART_PIN_RX;
    UART_BAUDRATE = UART_BAUD_115200;
    UART_ENABLE = 4u;
    UART_STARTTX = 1u;
    UART_STARTRX = 1u;
    TIMER_MODE = 0u;      /* timer */
    TIMER_BITMODE = 3u;   /* 32 bit */
    TIMER_PRESCALER = 0u; /* 16 MHz */
    TIMER_CLEAR = 1u;
    TIMER_START = 1u;
}

uint32_t sp_port_cycles(void)
{
    TIMER_CAPTURE0 = 1u;
    return TIMER_CC0;
}

int sp_port_read(uint8_t *buf, int max)
{
    int n = 0;
    while (n < max && UART_RXDRDY) {
        UART_RXDRDY = 0u; /* clear the event before reading: the next byte sets it again */
        buf[n++] = (uint8_t)UART_RXD;
    }
    return n;
}

int sp_port_wait_input(uint32_t timeout_ms)
{
    const uint32_t t0 = sp_port_cycles(), span = timeout_ms * SP_PORT_CYCLES_PER_MS;
    while (!(UART_RXDRDY)) {
        if (sp_port_cycles() - t0 >= span) return 0;
    }
    return 1;
}

void sp_port_write(const uint8_t *buf, int n)
{
    for (int i = 0; i < n; i++) {
        UART_TXDRDY = 0u;
        UART_TXD = buf[i];
        while (!UART_TXDRDY) {}
    }
}
