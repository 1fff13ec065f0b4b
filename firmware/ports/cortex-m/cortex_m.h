/* What the shared Cortex-M code (ports/cortex-m/) needs from a board's own driver files. */
#ifndef SP_CORTEX_M_H
#define SP_CORTEX_M_H

/* Bring the board's UART up (called by sp_port_init before the cycle counter starts). */
void sp_board_uart_init(void);

/* SysTick's period in processor cycles (systick.c): the cycle counter's 24-bit wrap, whose
 * interrupt also ends any WFI at least this often. */
#define SP_SYSTICK_PERIOD 0x01000000u

#endif /* SP_CORTEX_M_H */
