/* MPS2 AN386 (qemu): code in ZBT SSRAM1 at 0x0, data in SSRAM2/3 at 0x20000000. The sizes are
 * the board's; the budget tool compares the image against each target's own flash/RAM. */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x00000000, LENGTH = 4M
    RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 4M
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
