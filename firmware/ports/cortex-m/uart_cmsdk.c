/* Arm CMSDK APB UART (the MPS2 boards' UART0), polled. SP_UART_CMSDK_BASE comes from board.mk. */
#include <stdint.h>

#include "cortex_m.h"
#include "sp_port.h"

#define UART_DATA (*(volatile uint32_t *)(SP_UART_CMSDK_BASE + 0x00u))
#define UART_STATE (*(volatile uint32_t *)(SP_UART_CMSDK_BASE + 0x04u))
#define UART_CTRL (*(volatile uint32_t *)(SP_UART_CMSDK_BASE + 0x08u))
#define UART_BAUDDIV (*(volatile uint32_t *)(SP_UART_CMSDK_BASE + 0x10u))
#define UART_STATE_TXFULL 1u
#define UART_STATE_RXFULL 2u

void sp_board_uart_init(void) {
    UART_BAUDDIV = 16;
    UART_CTRL = 3u; /* TX and RX enable */
}

int sp_port_read(uint8_t *buf, int max) {
    int n = 0;
    while (n < max && (UART_STATE & UART_STATE_RXFULL)) buf[n++] = (uint8_t)UART_DATA;
    return n;
}

int sp_port_wait_input(uint32_t timeout_ms) {
    const uint32_t t0 = sp_port_cycles(), span = timeout_ms * SP_PORT_CYCLES_PER_MS;
    while (!(UART_STATE & UART_STATE_RXFULL)) {
        if (sp_port_cycles() - t0 >= span) return 0;
    }
    return 1;
}

void sp_port_write(const uint8_t *buf, int n) {
    for (int i = 0; i < n; i++) {
        while (UART_STATE & UART_STATE_TXFULL) {
        }
        UART_DATA = buf[i];
    }
}
