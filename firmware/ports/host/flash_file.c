/* Host port of sp_flash.h: the store is a file (--flash FILE; created erased, all 0xFF), or a RAM
 * array when no file is given. NOR rules are enforced exactly as sp_flash.h states them, so a
 * store driver that relies on rewriting bits fails here first.
 *
 * Power-cut hook (the harness, tests/test_powercut*.py): --cut-after N makes the N-th flash
 * operation (erase or write, counted from 1 since start) tear and the process exit at once with
 * status 3, as a power loss would: a write stores its first half (rounded down to the write unit)
 * and a page erase sets only its first half to 0xFF. "sparsepose-device: power cut at flash
 * operation N" goes to stderr first, so the harness can tell a cut from a crash.
 *
 * Host layout (pages of 4 KB, 8-byte write unit, like STM32L4/G4 double-word programming):
 *   slot A 256 KB at 0, slot B 256 KB at 256 K, boot state 2 pages, calibration 2 pages. */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "flash_file.h"
#include "sp_flash.h"
#include "sp_flash_nor.h"

#define PAGE       4096u
#define WUNIT      8u
#define SLOT_SIZE  (256u * 1024u)
#define STORE_SIZE SP_NOR_STORE_SIZE(SLOT_SIZE, PAGE)

/* the store without --flash, and the cache of the file; 8-byte aligned so that sp_port_flash_map
 * gives the loader aligned sections */
static uint8_t ram[STORE_SIZE] __attribute__((aligned(8)));
static int fd = -1;
static int ready;
static const char *path;
static long cut_after; /* 0: no cut */
static long ops;

int sp_host_flash_option(const char *a, const char *v)
{
    if (strcmp(a, "--flash") == 0) {
        if (v == NULL || *v == '\0') {
            fprintf(stderr, "sparsepose-device: --flash needs a FILE\n");
            return -1;
        }
        path = v;
        return 1;
    }
    if (strcmp(a, "--cut-after") == 0) {
        char *end = NULL;
        long n = v != NULL ? strtol(v, &end, 10) : -1;
        if (v == NULL || end == v || *end != '\0' || n < 1) {
            fprintf(stderr, "sparsepose-device: --cut-after needs a count >= 1, not %s\n", v ? v : "nothing");
            return -1;
        }
        cut_after = n;
        return 1;
    }
    return 0;
}

/* Write the byte range [off, off+n) of the cache to the file (a no-op without --flash). */
static int sync_range(uint32_t off, uint32_t n)
{
    if (fd < 0) return SP_FLASH_OK;
    while (n > 0) {
        ssize_t w = pwrite(fd, ram + off, n, (off_t)off);
        if (w < 0 && errno == EINTR) continue;
        if (w <= 0) return SP_FLASH_E_IO;
        off += (uint32_t)w;
        n -= (uint32_t)w;
    }
    return SP_FLASH_OK;
}

/* Open (or create erased) the store on first use. A file of another size is refused, not resized:
 * it belongs to another layout. */
static int open_store(void)
{
    if (ready) return fd >= 0 || path == NULL ? SP_FLASH_OK : SP_FLASH_E_IO;
    ready = 1;
    memset(ram, 0xFF, sizeof ram);
    if (path == NULL) return SP_FLASH_OK;
    fd = open(path, O_RDWR | O_CREAT, 0600);
    struct stat st;
    if (fd < 0 || fstat(fd, &st) != 0) {
        fprintf(stderr, "sparsepose-device: error: --flash %s: %s\n", path, strerror(errno));
        if (fd >= 0) close(fd);
        fd = -1;
        return SP_FLASH_E_IO;
    }
    if (st.st_size == 0) {
        return sync_range(0, STORE_SIZE); /* new: erased */
    }
    if ((uint64_t)st.st_size != STORE_SIZE) {
        fprintf(stderr, "sparsepose-device: error: --flash %s is %lld bytes, the host store is %u\n", path,
                (long long)st.st_size, STORE_SIZE);
        close(fd);
        fd = -1;
        return SP_FLASH_E_IO;
    }
    for (uint32_t off = 0; off < STORE_SIZE;) {
        ssize_t r = pread(fd, ram + off, STORE_SIZE - off, (off_t)off);
        if (r < 0 && errno == EINTR) continue;
        if (r <= 0) {
            close(fd);
            fd = -1;
            return SP_FLASH_E_IO;
        }
        off += (uint32_t)r;
    }
    return SP_FLASH_OK;
}

/* Count one flash operation; on the cut one, store the torn part and exit as a power loss does. */
static void maybe_cut(uint32_t off, uint32_t torn_len)
{
    ops++;
    if (cut_after == 0 || ops != cut_after) return;
    (void)sync_range(off, torn_len);
    fprintf(stderr, "sparsepose-device: power cut at flash operation %ld\n", ops);
    fflush(stderr);
    _exit(3);
}

int sp_port_flash_region(enum sp_flash_region r, sp_flash_region_info *info)
{
    if (open_store() != SP_FLASH_OK) return SP_FLASH_E_NONE;
    return sp_nor_region(r, SLOT_SIZE, PAGE, WUNIT, info);
}

int sp_port_flash_erase(uint32_t offset)
{
    if (open_store() != SP_FLASH_OK) return SP_FLASH_E_IO;
    if (offset >= STORE_SIZE) return SP_FLASH_E_RANGE;
    const uint32_t page = offset - offset % PAGE;
    memset(ram + page, 0xFF, PAGE / 2u);
    maybe_cut(page, PAGE / 2u);
    memset(ram + page + PAGE / 2u, 0xFF, PAGE / 2u);
    return sync_range(page, PAGE);
}

int sp_port_flash_write(uint32_t offset, const void *src, uint32_t len)
{
    if (open_store() != SP_FLASH_OK) return SP_FLASH_E_IO;
    const uint8_t *s = (const uint8_t *)src;
    const int rc = sp_nor_check_write(ram, STORE_SIZE, WUNIT, offset, s, len);
    if (rc != SP_FLASH_OK) return rc;
    const uint32_t torn = (len / 2u) - (len / 2u) % WUNIT;
    for (uint32_t i = 0; i < torn; i++) ram[offset + i] &= s[i];
    maybe_cut(offset, torn);
    for (uint32_t i = torn; i < len; i++) ram[offset + i] &= s[i];
    return sync_range(offset, len);
}

int sp_port_flash_read(uint32_t offset, void *dst, uint32_t len)
{
    if (open_store() != SP_FLASH_OK) return SP_FLASH_E_IO;
    if (sp_nor_check_range(STORE_SIZE, offset, len) != SP_FLASH_OK) return SP_FLASH_E_RANGE;
    memcpy(dst, ram + offset, len);
    return SP_FLASH_OK;
}

/* The cache is the store's content at every moment (a write or erase changes it before the file),
 * so it is the memory map of the store. */
const uint8_t *sp_port_flash_map(uint32_t offset)
{
    if (open_store() != SP_FLASH_OK || offset >= STORE_SIZE) return NULL;
    return ram + offset;
}
