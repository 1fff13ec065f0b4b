/* Pseudo-terminal link for the host build: the device is the pty master on fds 0/1. */
#define _XOPEN_SOURCE 600
#define _DEFAULT_SOURCE
#include <fcntl.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <unistd.h>

#include "sp_protocol_link.h"

static int pty_slave_keepalive = -1;

int sp_link_pty_open(char *name, size_t cap)
{
    int master = posix_openpt(O_RDWR | O_NOCTTY);
    if (master < 0) {
        return -1;
    }
    if (grantpt(master) != 0 || unlockpt(master) != 0) {
        close(master);
        return -1;
    }
    const char *slave = ptsname(master);
    if (slave == NULL || strlen(slave) + 1 > cap) {
        close(master);
        return -1;
    }
    memcpy(name, slave, strlen(slave) + 1);
    /* Hold the slave open ourselves: a client closing it must not hang up the master. The slave
     * is switched to raw mode so the line discipline passes every byte (0x00, CR, ...) unchanged. */
    pty_slave_keepalive = open(name, O_RDWR | O_NOCTTY);
    if (pty_slave_keepalive >= 0) {
        struct termios t;
        if (tcgetattr(pty_slave_keepalive, &t) == 0) {
            cfmakeraw(&t);
            tcsetattr(pty_slave_keepalive, TCSANOW, &t);
        }
    }
    if (dup2(master, 0) < 0 || dup2(master, 1) < 0) {
        close(master);
        return -1;
    }
    if (master > 1) {
        close(master);
    }
    return 0;
}
