/* The board port: byte I/O, a cycle/tick counter, exit, the board's facts and its device link. One
 * implementation per port (firmware/ports/<board>/, described by its board.mk). */
#ifndef SP_PORT_H
#define SP_PORT_H

#include <stdint.h>

void sp_port_init(void);
int sp_port_read(uint8_t *buf, int max); /* non-blocking, returns bytes read (0 if none) */
/* Block until input is waiting (1) or timeout_ms has passed (0); the device loop sleeps here with
 * the time to its next protocol timer (ISO-TP STmin, N_Cr, N_Bs), so timers fire on time and an
 * idle device does not spin. Host: poll(2) on the link; boards: the receive flag against
 * sp_port_cycles (a board whose UART interrupt is wired may WFI instead). */
int sp_port_wait_input(uint32_t timeout_ms);
/* timeout_ms meaning "no protocol timer is due": only for a port that says so in its board.mk
 * (SP_BOARD_IDLE_MAX_MS, app/device/main.c); it returns at input or at its own periodic wake-up. */
#define SP_PORT_WAIT_NO_DEADLINE 0xFFFFFFFFu
void sp_port_write(const uint8_t *buf, int n);
/* SysTick-derived tick counter on the board (under qemu -icount: proportional to instructions,
 * see docs/budget.md), a monotonic counter (microseconds) on host. */
uint32_t sp_port_cycles(void);
void sp_port_exit(int code);

/* Board facts, from ports/<board>/board.mk through the Makefile's -D flags (no app tests which
 * board it runs on):
 *   SP_BOARD_NAME        the board's name ("host", "mps2-an386", ...), INFO's build target
 *   SP_BOARD_CORE        its core ("host", "cortex-m4", ...): what a model image's core must match
 *   SP_BOARD_CPU_HZ      the clock sp_port_cycles counts (0 on host)
 *   SP_BOARD_CYCLES_US   1 when sp_port_cycles counts microseconds (host), 0 for processor cycles */
#define SP_PORT_CYCLES_PER_MS (SP_BOARD_CYCLES_US ? 1000u : SP_BOARD_CPU_HZ / 1000u)

/* Stack high-water mark in bytes since reset (the board paints its stack); 0 where not measured. */
uint32_t sp_port_stack_used(void);
/* A loop of exactly 2 * n instructions on a board (SUBS/BNE), a plain count-down on host: the
 * calibration of sp_port_cycles against instructions (app/common/sp_calib.h). */
void sp_port_known_loop(uint32_t n);

/* The device link (library part LINK: the board's BOARD_LINK_SRCS). A board has its UART; the host
 * takes --pty/--tcp/--stdio, --link and --can-*-id from the program's arguments. */
enum sp_port_link_kind { SP_PORT_LINK_AUTO = 0, SP_PORT_LINK_SERIAL = 1, SP_PORT_LINK_CAN = 2 };
typedef struct {
    uint8_t kind;       /* enum sp_port_link_kind (the values of enum sp_link_mode) */
    uint16_t can_rx_id; /* ISO-TP identifiers the device receives / sends on */
    uint16_t can_tx_id;
} sp_port_link;
#define SP_PORT_RUN      (-1) /* go on */
#define SP_PORT_LINK_NEW (-2) /* a new client replaced the old one: drop any partial input */
/* Open the link (link holds the defaults and gets the choice) and announce it. Returns SP_PORT_RUN,
 * or the status the program should exit with. */
int sp_port_link_open(int argc, char **argv, sp_port_link *link);
/* Nothing was read: wait for input (at most 1 ms when `busy`, else up to 20 ms). Returns
 * SP_PORT_RUN, SP_PORT_LINK_NEW, or the status the program should exit with. */
int sp_port_link_idle(int busy);

#endif /* SP_PORT_H */
