/* The board's persistent store behind the port interface, with NOR-flash rules (docs/hub.md).
 *
 * One flat store of pages; each region (the two model slots, the boot state, the calibration) is a
 * whole number of pages at an absolute offset. The rules every port enforces, because real NOR
 * flash has them and code that breaks them works on a file and corrupts a chip:
 *   - erase works on a whole page and sets every byte of it to 0xFF;
 *   - a write only clears bits (1 -> 0): writing a byte b over a stored byte s needs (s & b) == b;
 *   - a write starts at a multiple of the region's write_unit and has a length that is a multiple
 *     of it, and stays inside the store.
 * A violation returns SP_FLASH_E_RULE and changes nothing (the tests check for it). Implementations:
 * ports/host/flash_file.c (a file, --flash FILE, with the power-cut hook --cut-after N) and
 * ports/cortex-m/flash_ram.c (a RAM region on the qemu boards); the layout and the rule checks they
 * share are src/sp_flash_nor.h. */
#ifndef SP_FLASH_H
#define SP_FLASH_H

#include <stdint.h>

enum sp_flash_region {
    SP_FLASH_REGION_SLOT_A = 0,
    SP_FLASH_REGION_SLOT_B = 1,
    SP_FLASH_REGION_BOOT_STATE = 2,
    SP_FLASH_REGION_CALIBRATION = 3
};
#define SP_FLASH_REGION_COUNT 4

typedef struct {
    uint32_t offset;     /* absolute offset in the store, a multiple of page_size */
    uint32_t size;       /* bytes, a multiple of page_size */
    uint32_t page_size;  /* erase unit */
    uint32_t write_unit; /* program granularity and alignment (bytes, a power of two) */
} sp_flash_region_info;

#define SP_FLASH_OK      0
#define SP_FLASH_E_NONE  (-1) /* no such region / no store on this board */
#define SP_FLASH_E_RANGE (-2) /* outside the store */
#define SP_FLASH_E_RULE  (-3) /* NOR rule broken: misaligned, or a 0 -> 1 bit without erase */
#define SP_FLASH_E_IO    (-4) /* the backing store failed (host file) */

/* 0 and *info filled, or SP_FLASH_E_NONE when the board has no such region. */
int sp_port_flash_region(enum sp_flash_region r, sp_flash_region_info *info);
/* Erase the page that contains offset (all bytes 0xFF). */
int sp_port_flash_erase(uint32_t offset);
/* Program len bytes at offset (1 -> 0 only; offset and len multiples of write_unit). */
int sp_port_flash_write(uint32_t offset, const void *src, uint32_t len);
/* Read len bytes at offset. */
int sp_port_flash_read(uint32_t offset, void *dst, uint32_t len);
/* The store as memory: a pointer to the byte at offset, valid (and showing every later erase and
 * write) until the program ends, or NULL when the store is not memory-mapped or offset is outside
 * it. The model loader (src/sp_image.h) runs a model straight out of a slot through it. Stores
 * are mapped at an 8-byte aligned base, so a region's offset maps to an 8-byte aligned pointer. */
const uint8_t *sp_port_flash_map(uint32_t offset);

#endif /* SP_FLASH_H */
