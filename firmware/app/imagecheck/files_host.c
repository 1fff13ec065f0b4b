/* imagecheck on the host: [--flash FILE] [--slot-size N] [--shift S] [--files F...]. Each file of
 * --files is read into a heap block at S bytes past an 8-byte boundary (default 0) and put through sp_image_check_header (slot size: --slot-size,
 * default 256 KB), sp_image_load and sp_image_selftest; one line per file:
 *   file N stage=header|load|selftest|ok rc=R detail=D */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "flash_file.h"
#include "imagecheck.h"
#include "sp_image.h"

#define MAX_IMAGE (1024u * 1024u)

static uint32_t shift;

/* The file in a heap block of exactly shift + its length bytes (16-byte aligned by malloc), so
 * that ASan reports any read past the image's last byte. */
static uint8_t *read_file(const char *path, uint32_t *len)
{
    FILE *f = fopen(path, "rb");
    long n = -1;
    if (f != NULL && fseek(f, 0, SEEK_END) == 0) n = ftell(f);
    if (f == NULL || n < 0 || (unsigned long)n > MAX_IMAGE || fseek(f, 0, SEEK_SET) != 0) {
        fprintf(stderr, "imagecheck: error: cannot read %s (or it is larger than %u bytes)\n", path, MAX_IMAGE);
        if (f != NULL) fclose(f);
        return NULL;
    }
    uint8_t *block = malloc(shift + (size_t)n + (n == 0));
    if (block != NULL && fread(block + shift, 1, (size_t)n, f) != (size_t)n) {
        free(block);
        block = NULL;
    }
    fclose(f);
    if (block == NULL) fprintf(stderr, "imagecheck: error: cannot read %s\n", path);
    *len = (uint32_t)n;
    return block;
}

static int one_file(int n, const char *path, uint32_t slot_size, sp_workspace *ws)
{
    static sp_loaded_model m;
    uint32_t len = 0;
    uint8_t *block = read_file(path, &len);
    if (block == NULL) return 2;
    const uint8_t *img = block + shift;
    int16_t detail = 0;
    const char *stage = "header";
    int rc = 0; /* a file shorter than a header goes straight to sp_image_load (IMAGE_INCOMPLETE) */
    if (len >= SP_IMAGE_HEADER_SIZE) rc = sp_image_check_header(img, slot_size, NULL, &detail);
    if (rc == 0) {
        stage = "load";
        rc = sp_image_load(img, len, &m, &detail);
    }
    if (rc == 0) {
        stage = "selftest";
        rc = sp_image_selftest(&m, ws, &detail);
    }
    printf("file %d stage=%s rc=%d detail=%d\n", n, rc == 0 ? "ok" : stage, rc, detail);
    free(block);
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
        if (strcmp(argv[i], "--shift") == 0 && i + 1 < argc) {
            shift = (uint32_t)strtoul(argv[i + 1], NULL, 0) % 8u;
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
        fprintf(
            stderr,
            "imagecheck: error: unknown argument %s (expected --flash FILE, --slot-size N, --shift S, --files F...)\n",
            argv[i]);
        return 2;
    }
    for (int k = i + 1; k < argc; k++) {
        const int rc = one_file(k - i - 1, argv[k], slot_size, ws);
        if (rc != 0) return rc;
    }
    return 0;
}
