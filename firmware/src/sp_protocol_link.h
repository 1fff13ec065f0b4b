/* Host-build links for the device app (firmware/ports/host/link_*.c): they connect the process's
 * stdin/stdout (which the host port reads and writes) to a pseudo-terminal or a TCP socket on
 * 127.0.0.1 (the loop sleeps in sp_port_wait_input, ports/host/port_host.c). Not used on boards. */
#ifndef SP_PROTOCOL_LINK_H
#define SP_PROTOCOL_LINK_H

#include <stddef.h>

/* Create a pty, put its master on fds 0 and 1 (raw mode) and keep the slave open so that clients
 * may come and go. Writes the slave's path to name (capacity cap). Returns 0 or -1 (errno set). */
int sp_link_pty_open(char *name, size_t cap);

/* Listen on 127.0.0.1:port (0 = any free port) and return the bound port, or -1. */
int sp_link_tcp_listen(int port);
/* Accept one client and put it on fds 0 and 1 (with TCP_NODELAY: Nagle off); blocks. With
 * watch_parent != 0 it returns 1 as soon as getppid() differs from watch_parent (the starter died).
 * Returns 0 (a client is connected), 1 (parent gone) or -1 (error). */
int sp_link_tcp_accept(long watch_parent);
/* 1 when the TCP client has closed the connection (then call sp_link_tcp_accept again). */
int sp_link_tcp_closed(void);

#endif
