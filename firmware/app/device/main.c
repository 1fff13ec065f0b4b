/* The device application: the protocol loop (docs/protocol.md) on any port.
 *
 * Boards (mps2-an386): the UART carries the link; the link kind is detected automatically (COBS
 * frames or SLCAN lines, see docs/protocol.md 5.2). Host build: command-line flags
 *   --pty | --tcp PORT | --stdio      where the link is (default --pty; PORT 0 = any free port)
 *   --link serial|can|auto            protocol on it (default serial)
 *   --can-rx-id ID --can-tx-id ID     ISO-TP identifiers (default 0x6A0 / 0x6A8)
 *   --exit-with-parent                exit when the process that started it is gone (no orphans)
 * and it prints "sparsepose-device: URL" on stderr (the URL a host connects to). */
#if !defined(__arm__)
#define _POSIX_C_SOURCE 200809L /* getppid, pid_t */
#endif
#include <stdint.h>
#include <string.h>

#include "sp_port.h"
#include "sp_protocol_device.h"

#if defined(__arm__)
#define SP_BUILD_TARGET "mps2-an386"
#define SP_CYCLE_UNIT SP_CYCLES_CPU
#define SP_CPU_HZ 25000000u /* MPS2 AN386 SYSCLK: SysTick runs on the processor clock */
#define SP_CYCLES_PER_MS (SP_CPU_HZ / 1000u)
#else
#define SP_HOST_LINKS 1
#define SP_BUILD_TARGET "host"
#define SP_CYCLE_UNIT SP_CYCLES_US
#define SP_CPU_HZ 0u
#define SP_CYCLES_PER_MS 1000u /* the host port counts microseconds */
#include <stdio.h>
#include <stdlib.h>
#include <unistd.h>

#include "sp_protocol_link.h"
#endif

static sp_device dev;

static void write_link(void *ctx, const uint8_t *data, size_t n)
{
    (void)ctx;
    sp_port_write(data, (int)n);
}

/* Milliseconds from the cycle counter, wrap-safe (accumulates deltas). */
static uint32_t last_cycles;
static uint32_t carry_cycles;
static uint32_t now_ms;

static uint32_t tick_ms(void)
{
    uint32_t c = sp_port_cycles();
    uint32_t d = c - last_cycles;
    last_cycles = c;
    carry_cycles += d;
    now_ms += carry_cycles / SP_CYCLES_PER_MS;
    carry_cycles %= SP_CYCLES_PER_MS;
    return now_ms;
}

#if defined(SP_HOST_LINKS)
static long parse_id(const char *s, const char *flag)
{
    char *end = NULL;
    long v = strtol(s, &end, 0);
    if (end == s || *end != '\0' || v < 0 || v > 0x7FF) {
        fprintf(stderr, "sparsepose-device: %s %s is not an 11-bit CAN identifier\n", flag, s);
        exit(2);
    }
    return v;
}

int main(int argc, char **argv)
{
    sp_device_config cfg = {SP_BUILD_TARGET, SP_CYCLE_UNIT, SP_CPU_HZ, SP_LINK_SERIAL, SP_CAN_DEFAULT_RX_ID,
                            SP_CAN_DEFAULT_TX_ID};
    int use_tcp = 0, use_stdio = 0, tcp_port = 0;
    pid_t parent = 0; /* with --exit-with-parent: the starter's pid, watched in the loop */
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (strcmp(a, "--pty") == 0) {
            use_tcp = 0;
        } else if (strcmp(a, "--stdio") == 0) {
            use_stdio = 1;
        } else if (strcmp(a, "--exit-with-parent") == 0) {
            parent = getppid();
        } else if (strcmp(a, "--tcp") == 0 && v != NULL) {
            use_tcp = 1;
            tcp_port = atoi(v);
            i++;
        } else if (strcmp(a, "--link") == 0 && v != NULL) {
            if (strcmp(v, "serial") == 0) cfg.link = SP_LINK_SERIAL;
            else if (strcmp(v, "can") == 0) cfg.link = SP_LINK_CAN;
            else if (strcmp(v, "auto") == 0) cfg.link = SP_LINK_AUTO;
            else {
                fprintf(stderr, "sparsepose-device: --link must be serial, can or auto, not %s\n", v);
                return 2;
            }
            i++;
        } else if (strcmp(a, "--can-rx-id") == 0 && v != NULL) {
            cfg.can_rx_id = (uint16_t)parse_id(v, a);
            i++;
        } else if (strcmp(a, "--can-tx-id") == 0 && v != NULL) {
            cfg.can_tx_id = (uint16_t)parse_id(v, a);
            i++;
        } else {
            fprintf(stderr, "sparsepose-device: unknown or incomplete option %s\n"
                            "usage: %s [--pty | --tcp PORT | --stdio] [--link serial|can|auto] "
                            "[--can-rx-id ID] [--can-tx-id ID] [--exit-with-parent]\n", a, argv[0]);
            return 2;
        }
    }
    if (cfg.can_rx_id == cfg.can_tx_id) {
        fprintf(stderr, "sparsepose-device: --can-rx-id and --can-tx-id must differ\n");
        return 2;
    }
    const char *kind = cfg.link == SP_LINK_CAN ? "can" : (cfg.link == SP_LINK_AUTO ? "auto" : "serial");
    if (use_tcp) {
        int port = sp_link_tcp_listen(tcp_port);
        if (port < 0) {
            fprintf(stderr, "sparsepose-device: cannot listen on 127.0.0.1:%d\n", tcp_port);
            return 1;
        }
        fprintf(stderr, "sparsepose-device: socket://127.0.0.1:%d link=%s\n", port, kind);
        fflush(stderr);
        int r = sp_link_tcp_accept((long)parent);
        if (r != 0) {
            return r > 0 ? 0 : 1;
        }
    } else if (!use_stdio) {
        char name[128];
        if (sp_link_pty_open(name, sizeof name) != 0) {
            fprintf(stderr, "sparsepose-device: cannot create a pseudo-terminal\n");
            return 1;
        }
        fprintf(stderr, "sparsepose-device: %s link=%s\n", name, kind);
        fflush(stderr);
    }
#else
int main(void)
{
    const sp_device_config cfg = {SP_BUILD_TARGET, SP_CYCLE_UNIT, SP_CPU_HZ, SP_LINK_AUTO, SP_CAN_DEFAULT_RX_ID,
                                  SP_CAN_DEFAULT_TX_ID};
#endif
    sp_port_init();
    last_cycles = sp_port_cycles();
    sp_device_init(&dev, &cfg, write_link, NULL, sp_port_cycles);
    static uint8_t buf[256];
    for (;;) {
        int n = sp_port_read(buf, (int)sizeof buf);
        if (n > 0) {
            sp_device_poll(&dev, tick_ms());
            sp_device_feed(&dev, buf, (size_t)n);
            continue;
        }
        sp_device_poll(&dev, tick_ms());
#if defined(SP_HOST_LINKS)
        if (parent != 0 && getppid() != parent) {
            return 0; /* the starter is gone (killed without stopping us): do not linger */
        }
        if (use_tcp && sp_link_tcp_closed()) {
            /* The client went away: drop any partial frame and serve the next one. */
            sp_device_feed(&dev, (const uint8_t *)"\0", 1);
            int r = sp_link_tcp_accept((long)parent);
            if (r != 0) {
                return r > 0 ? 0 : 1;
            }
            continue;
        }
        sp_link_wait(sp_isotp_tx_busy(&dev.isotp) ? 1 : 20);
#endif
    }
}
