/* nRF51822 port (nRF51 Series Reference Manual v3.0): UART0 polled (8N1, 115200 baud), TIMER0 as a
 * free-running 32-bit counter at 16 MHz (PRESCALER 0) for sp_port_cycles, read through a capture
 * task. Under qemu -M microbit the timer advances with virtual time, so with -icount its ticks are
 * proportional to instructions as SysTick's are on the other boards.
 *
 * The wait for input sleeps in WFI, as on the CMSDK boards (ports/cortex-m/uart_cmsdk.c says why:
 * under qemu without -icount a busy poll keeps a host core at 100 % and starves qemu's main loop):
 * the wake-ups are UART0's RXDRDY event (IRQ 2, INTENSET.RXDRDY) and TIMER0's COMPARE[1] (IRQ 8, CC[1]
 * set to the deadline on the running counter; CC[0] stays the capture register of sp_port_cycles).
 * No handler is needed: PRIMASK is set around WFI, the interrupt sources and their NVIC lines are
 * enabled only while asleep and cleared (device first, then the NVIC's pending bit) before PRIMASK
 * is released. */
#include <stdint.h>

#include "sp_port.h"

#define REG(addr) (*(volatile uint32_t *)(addr))

#define UART0            0x40002000u
#define UART_STARTRX     REG(UART0 + 0x000u)
#define UART_STARTTX     REG(UART0 + 0x008u)
#define UART_RXDRDY      REG(UART0 + 0x108u)
#define UART_TXDRDY      REG(UART0 + 0x11Cu)
#define UART_INTENSET    REG(UART0 + 0x304u)
#define UART_INTENCLR    REG(UART0 + 0x308u)
#define UART_INT_RXDRDY  (1u << 2)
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
#define TIMER_COMPARE1  REG(TIMER0 + 0x144u) /* EVENTS_COMPARE[1] */
#define TIMER_INTENSET  REG(TIMER0 + 0x304u)
#define TIMER_INTENCLR  REG(TIMER0 + 0x308u)
#define TIMER_INT_CMP1  (1u << 17)
#define TIMER_MODE      REG(TIMER0 + 0x504u)
#define TIMER_BITMODE   REG(TIMER0 + 0x508u)
#define TIMER_PRESCALER REG(TIMER0 + 0x510u)
#define TIMER_CC0       REG(TIMER0 + 0x540u)
#define TIMER_CC1       REG(TIMER0 + 0x544u)

#define NVIC_ISER REG(0xE000E100u)
#define NVIC_ICER REG(0xE000E180u)
#define NVIC_ICPR REG(0xE000E280u)
#define WAKE_IRQS ((1u << 2) | (1u << 8)) /* UART0, TIMER0: peripheral id = address bits 12..16 */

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

/* Halt until RXDRDY or until TIMER0 reaches t0 + span (see the top of the file). */
static void sleep_until(uint32_t t0, uint32_t span)
{
    __asm volatile("cpsid i" ::: "memory");
    TIMER_COMPARE1 = 0u;
    TIMER_CC1 = t0 + span;
    TIMER_INTENSET = TIMER_INT_CMP1;
    UART_INTENSET = UART_INT_RXDRDY;
    NVIC_ICPR = WAKE_IRQS;
    NVIC_ISER = WAKE_IRQS;
    /* Checked after arming: a byte that came since raises its line, and a deadline still ahead
     * will match CC[1]; either ends WFI at once, even between this check and WFI. */
    if (!UART_RXDRDY && sp_port_cycles() - t0 < span) __asm volatile("dsb\n wfi" ::: "memory");
    NVIC_ICER = WAKE_IRQS;
    UART_INTENCLR = UART_INT_RXDRDY;
    TIMER_INTENCLR = TIMER_INT_CMP1;
    TIMER_COMPARE1 = 0u;
    NVIC_ICPR = WAKE_IRQS;
    __asm volatile("cpsie i\n isb" ::: "memory");
}

int sp_port_wait_input(uint32_t timeout_ms)
{
    const uint32_t t0 = sp_port_cycles(), span = timeout_ms * SP_PORT_CYCLES_PER_MS;
    while (!(UART_RXDRDY)) {
        if (sp_port_cycles() - t0 >= span) return 0;
        sleep_until(t0, span);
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
