/* The device link of the host build, from the program's arguments:
 *   --pty | --tcp PORT | --stdio      where the link is (default --pty; PORT 0 = any free port)
 *   --link serial|can|auto            protocol on it (default serial)
 *   --can-rx-id ID --can-tx-id ID     ISO-TP identifiers (default 0x6A0 / 0x6A8)
 *   --exit-with-parent                exit when the process that started it is gone (no orphans)
 *   --flash FILE, --cut-after N       the flash store and its power-cut hook (flash_file.c)
 * It prints "sparsepose-device: URL link=KIND" on stderr (the URL a host connects to; the Python
 * side, host/emulator.py, waits for that line). */
#define _POSIX_C_SOURCE 200809L /* getppid, pid_t */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "flash_file.h"
#include "sp_port.h"
#include "sp_protocol_link.h"

static int use_tcp;
static pid_t parent; /* with --exit-with-parent: the starter's pid, watched while idle */

static int parse_id(const char *s, const char *flag, uint16_t *out)
{
    char *end = NULL;
    long v = strtol(s, &end, 0);
    if (end == s || *end != '\0' || v < 0 || v > 0x7FF) {
        fprintf(stderr, "sparsepose-device: %s %s is not an 11-bit CAN identifier\n", flag, s);
        return 0;
    }
    *out = (uint16_t)v;
    return 1;
}

int sp_port_link_open(int argc, char **argv, sp_port_link *link)
{
    int use_stdio = 0, tcp_port = 0;
    link->kind = SP_PORT_LINK_SERIAL;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        const int fl = sp_host_flash_option(a, v); /* --flash FILE, --cut-after N (flash_file.c) */
        if (fl != 0) {
            if (fl < 0) return 2;
            i++;
        } else if (strcmp(a, "--pty") == 0) {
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
            if (strcmp(v, "serial") == 0)
                link->kind = SP_PORT_LINK_SERIAL;
            else if (strcmp(v, "can") == 0)
                link->kind = SP_PORT_LINK_CAN;
            else if (strcmp(v, "auto") == 0)
                link->kind = SP_PORT_LINK_AUTO;
            else {
                fprintf(stderr, "sparsepose-device: --link must be serial, can or auto, not %s\n", v);
                return 2;
            }
            i++;
        } else if (strcmp(a, "--can-rx-id") == 0 && v != NULL) {
            if (!parse_id(v, a, &link->can_rx_id)) return 2;
            i++;
        } else if (strcmp(a, "--can-tx-id") == 0 && v != NULL) {
            if (!parse_id(v, a, &link->can_tx_id)) return 2;
            i++;
        } else {
            fprintf(stderr,
                    "sparsepose-device: unknown or incomplete option %s\n"
                    "usage: %s [--pty | --tcp PORT | --stdio] [--link serial|can|auto] "
                    "[--can-rx-id ID] [--can-tx-id ID] [--exit-with-parent] [--flash FILE] [--cut-after N]\n",
                    a, argv[0]);
            return 2;
        }
    }
    if (link->can_rx_id == link->can_tx_id) {
        fprintf(stderr, "sparsepose-device: --can-rx-id and --can-tx-id must differ\n");
        return 2;
    }
    const char *kind = link->kind == SP_PORT_LINK_CAN ? "can" : (link->kind == SP_PORT_LINK_AUTO ? "auto" : "serial");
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
    return SP_PORT_RUN;
}

int sp_port_link_idle(int busy)
{
    if (parent != 0 && getppid() != parent) {
        return 0; /* the starter is gone (killed without stopping us): do not linger */
    }
    if (use_tcp && sp_link_tcp_closed()) {
        int r = sp_link_tcp_accept((long)parent); /* the client went away: serve the next one */
        if (r != 0) {
            return r > 0 ? 0 : 1;
        }
        return SP_PORT_LINK_NEW;
    }
    (void)busy; /* the loop then waits in sp_port_wait_input, until its next timer */
    return SP_PORT_RUN;
}
