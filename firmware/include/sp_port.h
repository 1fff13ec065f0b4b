/* The board port: byte I/O, a cycle/tick counter and exit. One implementation per port. */
#ifndef SP_PORT_H
#define SP_PORT_H

#include <stdint.h>

void sp_port_init(void);
int sp_port_read(uint8_t *buf, int max); /* non-blocking, returns bytes read (0 if none) */
void sp_port_write(const uint8_t *buf, int n);
/* SysTick-derived tick counter on the board (under qemu -icount: proportional to instructions,
 * see docs/budget.md), a monotonic counter (microseconds) on host. */
uint32_t sp_port_cycles(void);
void sp_port_exit(int code);

#endif /* SP_PORT_H */
