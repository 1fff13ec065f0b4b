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

#define PAGE       4096u
#define WUNIT      8u
#define SLOT_SIZE  (256u * 1024u)
#define STORE_SIZE (2u * SLOT_SIZE + 4u * PAGE)

static const sp_flash_region_info regions[SP_FLASH_REGION_COUNT] = {
    {0u, SLOT_SIZE, PAGE, WUNIT},
    {SLOT_SIZE, SLOT_SIZE, PAGE, WUNIT},
    {2u * SLOT_SIZE, 2u * PAGE, PAGE, WUNIT},
    {2u * SLOT_SIZE + 2u * PAGE, 2u * PAGE, PAGE, WUNIT},
};

static uint8_t store[STORE_SIZE] __attribute__((aligned(8)));
unsigned fuzz_flash_ops;

void fuzz_flash_erase_all(void)
{
    memset(store, 0xFF, sizeof store);
    fuzz_flash_ops = 0;
}

int sp_port_flash_region(enum sp_flash_region r, sp_flash_region_info *info)
{
    if ((unsigned)r >= SP_FLASH_REGION_COUNT) return SP_FLASH_E_NONE;
    *info = regions[r];
    return SP_FLASH_OK;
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
    CHECK(offset <= STORE_SIZE && len <= STORE_SIZE - offset);
    CHECK(offset % WUNIT == 0u && len % WUNIT == 0u);
    const uint8_t *s = (const uint8_t *)src;
    for (uint32_t i = 0; i < len; i++) {
        CHECK((store[offset + i] & s[i]) == s[i]); /* only 1 -> 0 */
        store[offset + i] &= s[i];
    }
    fuzz_flash_ops++;
    return SP_FLASH_OK;
}

int sp_port_flash_read(uint32_t offset, void *dst, uint32_t len)
{
    CHECK(offset <= STORE_SIZE && len <= STORE_SIZE - offset);
    memcpy(dst, store + offset, len);
    return SP_FLASH_OK;
}

const uint8_t *sp_port_flash_map(uint32_t offset)
{
    if (offset >= STORE_SIZE) return (const uint8_t *)0;
    return store + offset;
}
