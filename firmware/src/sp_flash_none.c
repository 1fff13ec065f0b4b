/* The flash port of a board that has none (sp_flash.h): weak definitions that report no region, so
 * the update and calibration stores say "no store" and the factory model and an uncalibrated
 * device keep working. A port with a store (ports/host/flash_file.c, ports/cortex-m/flash_ram.c)
 * defines the strong symbols, which the linker prefers. */
#include "sp_flash.h"

#define SP_WEAK __attribute__((weak))

SP_WEAK int sp_port_flash_region(enum sp_flash_region r, sp_flash_region_info *info)
{
    (void)r;
    (void)info;
    return SP_FLASH_E_NONE;
}

SP_WEAK int sp_port_flash_erase(uint32_t offset)
{
    (void)offset;
    return SP_FLASH_E_NONE;
}

SP_WEAK int sp_port_flash_write(uint32_t offset, const void *src, uint32_t len)
{
    (void)offset;
    (void)src;
    (void)len;
    return SP_FLASH_E_NONE;
}

SP_WEAK int sp_port_flash_read(uint32_t offset, void *dst, uint32_t len)
{
    (void)offset;
    (void)dst;
    (void)len;
    return SP_FLASH_E_NONE;
}

SP_WEAK const uint8_t *sp_port_flash_map(uint32_t offset)
{
    (void)offset;
    return (const uint8_t *)0;
}
