/* Host port (Linux): stdin/stdout, a monotonic microsecond counter, exit(). */
#define _POSIX_C_SOURCE 200809L
#include <poll.h>
#include <stdlib.h>
#include <time.h>
#include <unistd.h>

#include "sp_port.h"

void sp_port_init(void) {}

int sp_port_read(uint8_t *buf, int max)
{
    struct pollfd p = {0, POLLIN, 0};
    if (max <= 0 || poll(&p, 1, 0) <= 0 || !(p.revents & (POLLIN | POLLHUP))) return 0;
    const ssize_t n = read(0, buf, (size_t)max);
    return n > 0 ? (int)n : 0;
}

int sp_port_wait_input(uint32_t timeout_ms)
{
    struct pollfd p = {0, POLLIN, 0};
    const int ms = timeout_ms > 60000u ? 60000 : (int)timeout_ms;
    return poll(&p, 1, ms) > 0 ? 1 : 0; /* POLLHUP counts: the caller's read sees the hang-up */
}

void sp_port_write(const uint8_t *buf, int n)
{
    while (n > 0) {
        const ssize_t w = write(1, buf, (size_t)n);
        if (w <= 0) return;
        buf += w;
        n -= (int)w;
    }
}

uint32_t sp_port_cycles(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint32_t)((uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u);
}

void sp_port_exit(int code) { exit(code); }

uint32_t sp_port_stack_used(void) { return 0; /* not measured on host */ }

void sp_port_known_loop(uint32_t n)
{
    volatile uint32_t v = n;
    while (v) v--;
}
