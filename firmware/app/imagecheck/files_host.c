/* imagecheck on the host: [--flash FILE] [--slot-size N] [--files F...]. Each file of --files is read
 * into an 8-byte aligned buffer and put through sp_image_check_header (slot size: --slot-size,
 * default 256 KB), sp_image_load and sp_image_selftest; one line per file:
 *   file N stage=header|load|selftest|ok rc=R detail=D */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "flash_file.h"
#include "imagecheck.h"
#include "sp_image.h"

#define MAX_IMAGE (1024u * 1024u)

static uint64_t buf[MAX_IMAGE / 8u + 1u]; /* 8-byte aligned */

static int one_file(int n, const char *path, uint32_t slot_size, sp_workspace *ws)
{
    static sp_loaded_model m;
    FILE *f = fopen(path, "rb");
    if (f == NULL) {
        fprintf(stderr, "imagecheck: error: cannot open %s\n", path);
        return 2;
    }
    const size_t len = fread(buf, 1, sizeof buf, f);
    const int too_long = !feof(f);
    fclose(f);
    if (too_long) {
        fprintf(stderr, "imagecheck: error: %s is larger than %u bytes\n", path, MAX_IMAGE);
        return 2;
    }
    const uint8_t *img = (const uint8_t *)buf;
    int16_t detail = 0;
    const char *stage = "header";
    int rc = len < SP_IMAGE_HEADER_SIZE ? SP_PERR_IMAGE_HEADER : 0;
    if (rc == 0) rc = sp_image_check_header(img, slot_size, NULL, &detail);
    if (rc == 0) {
        stage = "load";
        rc = sp_image_load(img, (uint32_t)len, &m, &detail);
    }
    if (rc == 0) {
        stage = "selftest";
        rc = sp_image_selftest(&m, ws, &detail);
    }
    printf("file %d stage=%s rc=%d detail=%d\n", n, rc == 0 ? "ok" : stage, rc, detail);
    return 0;
}

int imagecheck_host(int argc, char **argv, sp_workspace *ws)
{
    uint32_t slot_size = 256u * 1024u;
    int i = 1;
    while (i < argc) {
        if (strcmp(argv[i], "--slot-size") == 0 && i + 1 < argc) {
            slot_size = (uint32_t)strtoul(argv[i + 1], NULL, 0);
            i += 2;
            continue;
        }
        const int r = sp_host_flash_option(argv[i], i + 1 < argc ? argv[i + 1] : NULL);
        if (r < 0) return 2;
        if (r == 0) break;
        i += 2;
    }
    if (i == argc) return -1;
    if (strcmp(argv[i], "--files") != 0) {
        fprintf(stderr, "imagecheck: error: unknown argument %s (expected --flash FILE, --slot-size N, --files F...)\n",
                argv[i]);
        return 2;
    }
    for (int k = i + 1; k < argc; k++) {
        const int rc = one_file(k - i - 1, argv[k], slot_size, ws);
        if (rc != 0) return rc;
    }
    return 0;
}
