# STM32F405 (Cortex-M4F at 168 MHz, 1 MB flash at 0x08000000, 128 KB SRAM at 0x20000000 + 64 KB CCM,
# not used): USART1 at 0x40011000 (register level, RM0090 section 30), SysTick. Emulated by qemu
# -M netduinoplus2 (its USART1 on the first -serial, SYSCLK 168 MHz); real boards are flashed with
# `sparsepose flash` (docs/flashing.md; the pyocd target stm32f405rgtx comes from its CMSIS pack:
# `pyocd pack install stm32f405rg`).
BOARD_DESCRIPTION := STM32F405 (Cortex-M4F, 1 MB flash, 128 KB SRAM), emulated by qemu netduinoplus2
BOARD_KIND := cross
BOARD_CORE := cortex-m4
BOARD_ISA := armv7em
BOARD_CPU_FLAGS := -mcpu=cortex-m4 -mthumb
BOARD_FLOAT_ABI := soft
BOARD_FPU := fpv4-sp-d16
BOARD_CYCLE_UNIT := cpu
BOARD_CPU_HZ := 168000000
BOARD_FLASH_ORIGIN := 0x08000000
BOARD_FLASH_SIZE := 1048576
BOARD_RAM_ORIGIN := 0x20000000
BOARD_RAM_SIZE := 131072
BOARD_LDSCRIPT := ports/cortex-m/cortex_m.ld
BOARD_LINKS := uart
BOARD_UART := USART1 0x40011000
BOARD_CFLAGS := -DSP_USART_BASE=0x40011000u
BOARD_SRCS := ports/cortex-m/startup.c ports/cortex-m/cortex_m.c ports/cortex-m/systick.c ports/stm32f405/usart.c
BOARD_LINK_SRCS := ports/cortex-m/link_uart.c
BOARD_QEMU_MACHINE := netduinoplus2
BOARD_QEMU_ARGS := -semihosting-config enable=on,target=native -icount shift=0
BOARD_PROBE_TARGET := stm32f405rgtx
