/* The device link of a board: its UART, the link kind detected from the first message (COBS
 * frames or SLCAN lines, docs/protocol.md 5.2). No arguments, nothing to wait on (the loop polls). */
#include "sp_port.h"

int sp_port_link_open(int argc, char **argv, sp_port_link *link)
{
    (void)argc;
    (void)argv;
    link->kind = SP_PORT_LINK_AUTO;
    return SP_PORT_RUN;
}

int sp_port_link_idle(int busy)
{
    (void)busy;
    return SP_PORT_RUN;
}
