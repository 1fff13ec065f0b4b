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
# the firmware links the first 96 KB of the SRAM; the top 32 KB hold the flash store (below)
BOARD_RAM_SIZE := 98304
BOARD_LDSCRIPT := ports/cortex-m/cortex_m.ld
BOARD_LINKS := uart
BOARD_UART := USART1 0x40011000
# The flash store (docs/hub.md) is ports/cortex-m/flash_ram.c in the top 32 KB of the SRAM, at
# 0x20018000: a qemu stand-in. qemu 7.2 models neither the STM32F4 flash interface (FLASH_CR/SR) nor
# the CCM RAM at 0x10000000 (its netduinoplus2 maps only flash and 192 KB of SRAM), and a real chip
# needs a driver for its 16/64/128 KB flash sectors. 2 KB pages, word writes, slots A/B of 10 KB,
# boot state and calibration 4 KB each: 30 KB with the format-mark page.
# The device loop's idle wait has no 20 ms cap here: with nothing due it sleeps until input or
# SysTick's wrap (ports/stm32f405/usart.c says why the board has no other wake-up timer).
BOARD_CFLAGS := -DSP_USART_BASE=0x40011000u -DSP_BOARD_IDLE_MAX_MS=SP_PORT_WAIT_NO_DEADLINE -DSP_FLASH_RAM_BASE=0x20018000u -DSP_FLASH_RAM_PAGE_SIZE=2048u \
	-DSP_FLASH_RAM_WRITE_UNIT=4u -DSP_FLASH_RAM_SLOT_SIZE=10240u
BOARD_SRCS := ports/cortex-m/startup.c ports/cortex-m/cortex_m.c ports/cortex-m/systick.c ports/stm32f405/usart.c \
	ports/cortex-m/flash_ram.c
BOARD_LINK_SRCS := ports/cortex-m/link_uart.c
BOARD_QEMU_MACHINE := netduinoplus2
BOARD_QEMU_ARGS := -semihosting-config enable=on,target=native -icount shift=0
BOARD_PROBE_TARGET := stm32f405rgtx
