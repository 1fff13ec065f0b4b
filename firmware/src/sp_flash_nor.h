/* What every flash store of sp_flash.h shares: the region layout and the NOR-rule checks.
 *
 * The stores (ports/host/flash_file.c, ports/cortex-m/flash_ram.c, fuzz/device/fuzz_flash.c) differ
 * in where the bytes live (a file and its cache, a RAM region, a fuzzer's array) and in what a
 * broken rule does (an error code, a trap); the layout and the rules are one fact, kept here.
 * Header-only so that every port and harness gets it without a build change. */
#ifndef SP_FLASH_NOR_H
#define SP_FLASH_NOR_H

#include <stdint.h>

#include "sp_flash.h"

/* Bytes of a store with two slots of `slot` bytes, then the boot state and the calibration, two
 * pages each (two copies of a record). */
#define SP_NOR_STORE_SIZE(slot, page) (2u * (slot) + 4u * (page))

/* Region r of that layout; SP_FLASH_E_NONE for an unknown region. */
static inline int sp_nor_region(enum sp_flash_region r, uint32_t slot, uint32_t page, uint32_t wunit,
                                sp_flash_region_info *info)
{
    const uint32_t offset[SP_FLASH_REGION_COUNT] = {0u, slot, 2u * slot, 2u * slot + 2u * page};
    const uint32_t size[SP_FLASH_REGION_COUNT] = {slot, slot, 2u * page, 2u * page};
    if ((unsigned)r >= SP_FLASH_REGION_COUNT) return SP_FLASH_E_NONE;
    info->offset = offset[r];
    info->size = size[r];
    info->page_size = page;
    info->write_unit = wunit;
    return SP_FLASH_OK;
}

/* SP_FLASH_OK when [offset, offset + len) lies inside a store of `store_size` bytes. */
static inline int sp_nor_check_range(uint32_t store_size, uint32_t offset, uint32_t len)
{
    return offset > store_size || len > store_size - offset ? SP_FLASH_E_RANGE : SP_FLASH_OK;
}

/* SP_FLASH_OK when writing src[0..len) over mem (the store) at offset keeps the rules: inside the
 * store, offset and length multiples of the write unit, and only 1 -> 0 bits. Checked before any
 * byte changes, so a refused write changes nothing. */
static inline int sp_nor_check_write(const uint8_t *mem, uint32_t store_size, uint32_t wunit, uint32_t offset,
                                     const uint8_t *src, uint32_t len)
{
    const int rc = sp_nor_check_range(store_size, offset, len);
    if (rc != SP_FLASH_OK) return rc;
    if (offset % wunit != 0u || len % wunit != 0u) return SP_FLASH_E_RULE;
    for (uint32_t i = 0; i < len; i++) {
        if ((mem[offset + i] & src[i]) != src[i]) return SP_FLASH_E_RULE; /* a 0 -> 1 bit needs an erase */
    }
    return SP_FLASH_OK;
}

#endif /* SP_FLASH_NOR_H */
