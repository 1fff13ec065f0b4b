/* MPS2 AN386 port: CMSDK APB UART0, SysTick tick counter, semihosting exit. */
#include <stdint.h>

#include "sp_port.h"

#define UART0_BASE 0x40004000u
#define UART_DATA (*(volatile uint32_t *)(UART0_BASE + 0x00u))
#define UART_STATE (*(volatile uint32_t *)(UART0_BASE + 0x04u))
#define UART_CTRL (*(volatile uint32_t *)(UART0_BASE + 0x08u))
#define UART_BAUDDIV (*(volatile uint32_t *)(UART0_BASE + 0x10u))
#define UART_STATE_TXFULL 1u
#define UART_STATE_RXFULL 2u

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define SYST_RELOAD 0x00FFFFFFu

static volatile uint32_t systick_wraps;

void SysTick_Handler(void) { systick_wraps++; }

void sp_port_init(void) {
    UART_BAUDDIV = 16;
    UART_CTRL = 3u; /* TX and RX enable */
    SYST_RVR = SYST_RELOAD;
    SYST_CVR = 0;
    SYST_CSR = 7u; /* processor clock, interrupt, enable */
}

int sp_port_read(uint8_t *buf, int max) {
    int n = 0;
    while (n < max && (UART_STATE & UART_STATE_RXFULL)) buf[n++] = (uint8_t)UART_DATA;
    return n;
}

void sp_port_write(const uint8_t *buf, int n) {
    for (int i = 0; i < n; i++) {
        while (UART_STATE & UART_STATE_TXFULL) {
        }
        UART_DATA = buf[i];
    }
}

uint32_t sp_port_cycles(void) {
    uint32_t hi, lo;
    do {
        hi = systick_wraps;
        lo = SYST_CVR;
    } while (hi != systick_wraps);
    /* lo counts RELOAD..1, 0 (the wrap interrupt fires on reaching 0): ticks within the period */
    return hi * (SYST_RELOAD + 1u) + ((SYST_RELOAD - lo + 1u) & SYST_RELOAD);
}

static int semihost(int op, void *arg) {
    register int r0 __asm("r0") = op;
    register void *r1 __asm("r1") = arg;
    __asm volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void sp_port_exit(int code) {
    /* SYS_EXIT_EXTENDED (0x20): {ADP_Stopped_ApplicationExit, code}; qemu exits with `code` */
    uint32_t block[2] = {0x20026u, (uint32_t)code};
    semihost(0x20, block);
    for (;;) {
    }
}
