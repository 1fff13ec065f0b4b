/* flashcheck [--flash FILE] [--cut-after N] OP...: run flash port operations in order and print
 * one line per operation ("ok", "rc N" or, for read, the bytes in hex). OPs:
 *   region R          the region's "offset size page_size write_unit"
 *   erase OFF         sp_port_flash_erase
 *   write OFF HEX     sp_port_flash_write of the bytes HEX
 *   read OFF LEN      sp_port_flash_read
 * Numbers take C prefixes (0x...). Exit 0, or 2 on a malformed command line. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "flash_file.h"
#include "sp_flash.h"

#define MAX_BYTES 5000 /* more than one 4 KB page */

static int number(const char *s, uint32_t *out)
{
    char *end = NULL;
    unsigned long v = strtoul(s, &end, 0);
    if (s[0] == '\0' || s[0] == '-' || *end != '\0' || v > 0xFFFFFFFFul) return 0;
    *out = (uint32_t)v;
    return 1;
}

static int hexbytes(const char *s, uint8_t *out, uint32_t *n)
{
    size_t len = strlen(s);
    if (len % 2 != 0 || len / 2 > MAX_BYTES) return 0;
    for (size_t i = 0; i < len / 2; i++) {
        unsigned v;
        if (sscanf(s + 2 * i, "%2x", &v) != 1) return 0;
        out[i] = (uint8_t)v;
    }
    *n = (uint32_t)(len / 2);
    return 1;
}

static int usage(const char *what)
{
    fprintf(stderr, "flashcheck: error: %s\n", what);
    return 2;
}

int main(int argc, char **argv)
{
    static uint8_t buf[MAX_BYTES];
    int i = 1;
    while (i < argc) {
        int r = sp_host_flash_option(argv[i], i + 1 < argc ? argv[i + 1] : NULL);
        if (r < 0) return 2;
        if (r == 0) break;
        i += 2;
    }
    while (i < argc) {
        const char *op = argv[i];
        uint32_t off = 0, n = 0;
        int rc;
        if (strcmp(op, "region") == 0 && i + 1 < argc && number(argv[i + 1], &off)) {
            sp_flash_region_info info;
            rc = sp_port_flash_region((enum sp_flash_region)off, &info);
            if (rc == 0)
                printf("%u %u %u %u\n", info.offset, info.size, info.page_size, info.write_unit);
            else
                printf("rc %d\n", rc);
            i += 2;
            continue;
        } else if (strcmp(op, "erase") == 0 && i + 1 < argc && number(argv[i + 1], &off)) {
            rc = sp_port_flash_erase(off);
            i += 2;
        } else if (strcmp(op, "write") == 0 && i + 2 < argc && number(argv[i + 1], &off) &&
                   hexbytes(argv[i + 2], buf, &n)) {
            rc = sp_port_flash_write(off, buf, n);
            i += 3;
        } else if (strcmp(op, "read") == 0 && i + 2 < argc && number(argv[i + 1], &off) && number(argv[i + 2], &n) &&
                   n <= MAX_BYTES) {
            rc = sp_port_flash_read(off, buf, n);
            i += 3;
            if (rc == 0) {
                for (uint32_t k = 0; k < n; k++) printf("%02x", buf[k]);
                printf("\n");
                continue;
            }
        } else {
            return usage("expected region R | erase OFF | write OFF HEX | read OFF LEN");
        }
        if (rc == 0)
            printf("ok\n");
        else
            printf("rc %d\n", rc);
    }
    return 0;
}
