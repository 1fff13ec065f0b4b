/* imagecheck's host-only part (files_host.c; files_none.c on boards). */
#ifndef IMAGECHECK_H
#define IMAGECHECK_H

#include "sp_infer.h"

/* Parse the host options (--flash FILE) and run `--files F...` when given: returns -1 to go on
 * with the slot checks, else the exit status. */
int imagecheck_host(int argc, char **argv, sp_workspace *ws);

#endif /* IMAGECHECK_H */
