/* The linker script of every Cortex-M board. The memory map is the board's: the Makefile passes
 * BOARD_FLASH_ORIGIN/SIZE and BOARD_RAM_ORIGIN/SIZE of ports/<board>/board.mk as --defsym, so the
 * map is written once, in board.mk. Vector table first in flash, .data loaded from flash, then
 * .bss and the stack (STACK_SIZE, default 16 KB) in RAM; the link fails when either overflows. */
MEMORY
{
    FLASH (rx) : ORIGIN = __sp_flash_origin, LENGTH = __sp_flash_size
    RAM (rwx)  : ORIGIN = __sp_ram_origin, LENGTH = __sp_ram_size
}
STACK_SIZE = DEFINED(STACK_SIZE) ? STACK_SIZE : 0x4000;
ENTRY(Reset_Handler)
SECTIONS
{
    .text :
    {
        KEEP(*(.vectors))
        *(.text*)
        . = ALIGN(4);
    } > FLASH
    .rodata :
    {
        *(.rodata*)
        . = ALIGN(4);
    } > FLASH
    .ARM.exidx : { *(.ARM.exidx*) } > FLASH
    __etext_data = .;
    .data : AT(__etext_data)
    {
        __data_start__ = .;
        *(.data*)
        . = ALIGN(4);
        __data_end__ = .;
    } > RAM
    .bss (NOLOAD) :
    {
        __bss_start__ = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(4);
        __bss_end__ = .;
    } > RAM
    .stack (NOLOAD) :
    {
        . = ALIGN(8);
        __stack_limit__ = .;
        . = . + STACK_SIZE;
        __stack_top__ = .;
    } > RAM
    end = __bss_end__;
}
