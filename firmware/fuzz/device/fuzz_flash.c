/* The device fuzzer's flash store (sp_flash.h): a RAM array with the host port's layout and NOR rules
 * (ports/host/flash_file.c without --flash): pages of 4 KB, 8-byte write unit; slot A 256 KB, slot B
 * 256 KB, boot state 2 pages, calibration 2 pages. Every input starts from an erased store
 * (fuzz_flash_erase_all), so an input replays alone. A store driver (the update engine, the
 * calibration store) that programs a 0 bit back to 1 without an erase, writes off its write unit or
 * outside the store traps here: their drivers keep to the rules for every input. */
#include <string.h>

#include "fuzz_flash.h"
#include "host_peer.h"
#include "sp_flash.h"
#include "sp_flash_nor.h"

#define PAGE       4096u
#define WUNIT      8u
#define SLOT_SIZE  (256u * 1024u)
#define STORE_SIZE SP_NOR_STORE_SIZE(SLOT_SIZE, PAGE)

static uint8_t store[STORE_SIZE] __attribute__((aligned(8)));
unsigned fuzz_flash_ops;

void fuzz_flash_erase_all(void)
{
    memset(store, 0xFF, sizeof store);
    fuzz_flash_ops = 0;
}

int sp_port_flash_region(enum sp_flash_region r, sp_flash_region_info *info)
{
    return sp_nor_region(r, SLOT_SIZE, PAGE, WUNIT, info);
}

int sp_port_flash_erase(uint32_t offset)
{
    CHECK(offset < STORE_SIZE);
    fuzz_flash_ops++;
    memset(store + (offset - offset % PAGE), 0xFF, PAGE);
    return SP_FLASH_OK;
}

int sp_port_flash_write(uint32_t offset, const void *src, uint32_t len)
{
    const uint8_t *s = (const uint8_t *)src;
    CHECK(sp_nor_check_write(store, STORE_SIZE, WUNIT, offset, s, len) == SP_FLASH_OK);
    for (uint32_t i = 0; i < len; i++) store[offset + i] &= s[i];
    fuzz_flash_ops++;
    return SP_FLASH_OK;
}

int sp_port_flash_read(uint32_t offset, void *dst, uint32_t len)
{
    CHECK(sp_nor_check_range(STORE_SIZE, offset, len) == SP_FLASH_OK);
    memcpy(dst, store + offset, len);
    return SP_FLASH_OK;
}

const uint8_t *sp_port_flash_map(uint32_t offset)
{
    if (offset >= STORE_SIZE) return (const uint8_t *)0;
    return store + offset;
}
