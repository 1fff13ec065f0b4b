/* Cortex-M startup shared by the emulated and real boards (ARMv6-M and ARMv7-M/ARMv8-M mainline):
 * vector table, reset handler (copy .data, zero .bss, paint the stack), and the stack high-water
 * mark. The linker script of the board (BOARD_LDSCRIPT, ports/cortex-m/sections.ld) provides the
 * symbols and places .vectors first in flash. */
#include <stdint.h>

#include "sp_port.h"

extern uint32_t __etext_data, __data_start__, __data_end__, __bss_start__, __bss_end__;
extern uint32_t __stack_limit__, __stack_top__;
extern int main(int argc, char **argv); /* called as crt0 does: main(0, NULL) */
void Reset_Handler(void);
void Default_Handler(void);
void SysTick_Handler(void) __attribute__((weak, alias("Default_Handler")));

#define SP_STACK_PAINT 0x5AA5F00Du

__attribute__((section(".vectors"), used)) static void (*const vectors[16 + 32])(void) = {
    (void (*)(void))(&__stack_top__),
    Reset_Handler,
    Default_Handler,
    Default_Handler,
    Default_Handler,
    Default_Handler,
    Default_Handler,
    0,
    0,
    0,
    0,
    Default_Handler,
    Default_Handler,
    0,
    Default_Handler,
    SysTick_Handler,
};

void Reset_Handler(void)
{
#if SP_BOARD_FPU
    /* grant CP10/CP11 (the FPU): the library never uses it, third-party benchmark code may */
    *(volatile uint32_t *)0xE000ED88u |= 0xFu << 20;
    __asm volatile("dsb\n isb" ::: "memory");
#endif
    uint32_t *src = &__etext_data, *dst = &__data_start__;
    while (dst < &__data_end__) *dst++ = *src++;
    for (dst = &__bss_start__; dst < &__bss_end__; dst++) *dst = 0;
    /* paint the stack below the current frame for the high-water measurement */
    uint32_t *sp;
    __asm volatile("mov %0, sp" : "=r"(sp));
    for (dst = &__stack_limit__; dst < sp - 16; dst++) *dst = SP_STACK_PAINT;
    main(0, (char **)0);
    for (;;) {}
}

void Default_Handler(void)
{
    for (;;) {}
}

uint32_t sp_port_stack_used(void)
{
    const uint32_t *p = &__stack_limit__;
    while (p < &__stack_top__ && *p == SP_STACK_PAINT) p++;
    return (uint32_t)((const uint8_t *)&__stack_top__ - (const uint8_t *)p);
}
