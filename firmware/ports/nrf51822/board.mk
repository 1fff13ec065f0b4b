# nRF51822 (Cortex-M0 at 16 MHz, 256 KB flash at 0x0, 16 KB RAM at 0x20000000): UART0 at 0x40002000
# and TIMER0 (32-bit, 16 MHz) as the cycle counter; ARMv6-M: no DSP extension, the ARMv6-M assembly kernels
# (sources.mk SP_KERNEL_ASM_armv6m; PORTABLE=1: the portable C). Emulated by qemu -M microbit (the BBC micro:bit's nRF51822).
BOARD_DESCRIPTION := nRF51822 (Cortex-M0, 256 KB flash, 16 KB RAM), emulated by qemu microbit
BOARD_KIND := cross
BOARD_CORE := cortex-m0
BOARD_ISA := armv6m
BOARD_CPU_FLAGS := -mcpu=cortex-m0 -mthumb
BOARD_FLOAT_ABI := soft
BOARD_FPU :=
BOARD_CYCLE_UNIT := cpu
BOARD_CPU_HZ := 16000000
BOARD_FLASH_ORIGIN := 0x00000000
BOARD_FLASH_SIZE := 262144
BOARD_RAM_ORIGIN := 0x20000000
BOARD_RAM_SIZE := 16384
BOARD_STACK_SIZE := 0x800
BOARD_LDSCRIPT := ports/cortex-m/cortex_m.ld
BOARD_LINKS := uart
BOARD_UART := UART0 0x40002000
BOARD_SRCS := ports/cortex-m/startup.c ports/cortex-m/cortex_m.c ports/nrf51822/port_nrf51.c
BOARD_LINK_SRCS := ports/cortex-m/link_uart.c
BOARD_QEMU_MACHINE := microbit
BOARD_QEMU_ARGS := -semihosting-config enable=on,target=native -icount shift=0
BOARD_PROBE_TARGET := nrf51822
