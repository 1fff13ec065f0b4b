/* sp_flash.h on a board without a flash driver of its own: the store lives in a RAM region the
 * linker does not use (board.mk: -DSP_FLASH_RAM_BASE=ADDR, e.g. the 16 MB PSRAM of qemu's MPS2
 * boards at 0x21000000), with the NOR rules enforced as on the host port (ports/host/flash_file.c).
 *
 * The first word of the region is a format mark: RAM that does not carry it (a fresh qemu, whose
 * RAM is zero) is erased to 0xFF once, so the store starts erased as real flash does. A store that
 * carries it is kept, which is how a store survives across qemu runs: qemu's generic loader puts a
 * saved image of the region back before reset (`-device loader,file=STORE,addr=0x21000000,
 * force-raw=on`, docs/hub.md).
 *
 * Layout (the defaults: the mps2 boards' PSRAM), each overridable from the board's BOARD_CFLAGS:
 *   SP_FLASH_RAM_PAGE_SIZE 4096 (the erase unit), SP_FLASH_RAM_WRITE_UNIT 4 (word programming, as
 *   on STM32F4 at 2.7-3.6 V), SP_FLASH_RAM_SLOT_SIZE 256 KB (a multiple of the page size);
 *   the region holds the format-mark page, slot A, slot B, boot state 2 pages, calibration 2 pages.
 * The STM32F405 port (qemu netduinoplus2) puts a small store in the top 32 KB of its SRAM: 2 KB
 * pages, 10 KB slots, 30 KB in all (ports/stm32f405/board.mk). */
#include <stdint.h>
#include <string.h>

#include "sp_flash.h"
#include "sp_flash_nor.h"

#ifndef SP_FLASH_RAM_BASE
#error "ports/cortex-m/flash_ram.c needs -DSP_FLASH_RAM_BASE=ADDR in the board's BOARD_CFLAGS"
#endif

#ifndef SP_FLASH_RAM_PAGE_SIZE
#define SP_FLASH_RAM_PAGE_SIZE 4096u
#endif
#ifndef SP_FLASH_RAM_WRITE_UNIT
#define SP_FLASH_RAM_WRITE_UNIT 4u
#endif
#ifndef SP_FLASH_RAM_SLOT_SIZE
#define SP_FLASH_RAM_SLOT_SIZE (256u * 1024u)
#endif

#define PAGE       ((uint32_t)SP_FLASH_RAM_PAGE_SIZE)
#define WUNIT      ((uint32_t)SP_FLASH_RAM_WRITE_UNIT)
#define SLOT_SIZE  ((uint32_t)SP_FLASH_RAM_SLOT_SIZE)
#define STORE_SIZE SP_NOR_STORE_SIZE(SLOT_SIZE, PAGE)
#define MARK       0x53504631u /* "SPF1" */

#if SP_FLASH_RAM_SLOT_SIZE % SP_FLASH_RAM_PAGE_SIZE != 0 || SP_FLASH_RAM_PAGE_SIZE % 8 != 0 || \
    SP_FLASH_RAM_PAGE_SIZE % SP_FLASH_RAM_WRITE_UNIT != 0
#error "flash_ram.c: the slot size must be whole pages, the page size a multiple of 8 and of the write unit"
#endif

static volatile uint32_t *const mark = (volatile uint32_t *)SP_FLASH_RAM_BASE;
#define STORE ((uint8_t *)(SP_FLASH_RAM_BASE + PAGE))

static void format_once(void)
{
    if (*mark != MARK) {
        memset(STORE, 0xFF, STORE_SIZE);
        *mark = MARK;
    }
}

int sp_port_flash_region(enum sp_flash_region r, sp_flash_region_info *info)
{
    format_once();
    return sp_nor_region(r, SLOT_SIZE, PAGE, WUNIT, info);
}

int sp_port_flash_erase(uint32_t offset)
{
    format_once();
    if (offset >= STORE_SIZE) return SP_FLASH_E_RANGE;
    memset(STORE + (offset - offset % PAGE), 0xFF, PAGE);
    return SP_FLASH_OK;
}

int sp_port_flash_write(uint32_t offset, const void *src, uint32_t len)
{
    format_once();
    const uint8_t *s = (const uint8_t *)src;
    const int rc = sp_nor_check_write(STORE, STORE_SIZE, WUNIT, offset, s, len);
    if (rc != SP_FLASH_OK) return rc;
    uint8_t *d = STORE + offset;
    for (uint32_t i = 0; i < len; i++) d[i] &= s[i];
    return SP_FLASH_OK;
}

int sp_port_flash_read(uint32_t offset, void *dst, uint32_t len)
{
    format_once();
    if (sp_nor_check_range(STORE_SIZE, offset, len) != SP_FLASH_OK) return SP_FLASH_E_RANGE;
    memcpy(dst, STORE + offset, len);
    return SP_FLASH_OK;
}

/* The region is RAM on the bus: the store is its own memory map (SP_FLASH_RAM_BASE + PAGE is
 * 8-byte aligned when the base is). */
const uint8_t *sp_port_flash_map(uint32_t offset)
{
    format_once();
    if (offset >= STORE_SIZE) return (const uint8_t *)0;
    return STORE + offset;
}
