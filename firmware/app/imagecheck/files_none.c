/* imagecheck on a board: no command line, the store is the board's (ports/cortex-m/flash_ram.c). */
#include "imagecheck.h"

int imagecheck_host(int argc, char **argv, sp_workspace *ws)
{
    (void)argc;
    (void)argv;
    (void)ws;
    return -1;
}
