# Arm MPS2+ FPGA image AN385: Cortex-m3 with the CMSDK APB UART0 at 0x40004000 and a 25 MHz SysTick, as qemu
# -M mps2-an385 emulates it: a build-and-measure target for the Cortex-m3 (docs/budget.md), and an
# emulated device (sparsepose device start --target mps2-an385).
BOARD_DESCRIPTION := Arm MPS2+ AN385 (Cortex-m3), emulated by qemu mps2-an385
BOARD_KIND := cross
BOARD_CORE := cortex-m3
BOARD_ISA := armv7m
BOARD_CPU_FLAGS := -mcpu=cortex-m3 -mthumb
BOARD_FLOAT_ABI := soft
BOARD_FPU := 
BOARD_CYCLE_UNIT := cpu
BOARD_CPU_HZ := 25000000
# code in ZBT SSRAM1 at 0x0, data in SSRAM2/3 at 0x20000000
BOARD_FLASH_ORIGIN := 0x00000000
BOARD_FLASH_SIZE := 4194304
BOARD_RAM_ORIGIN := 0x20000000
BOARD_RAM_SIZE := 4194304
BOARD_LDSCRIPT := ports/cortex-m/cortex_m.ld
BOARD_LINKS := uart
BOARD_UART := UART0 0x40004000
BOARD_CFLAGS := -DSP_UART_CMSDK_BASE=0x40004000u -DSP_FLASH_RAM_BASE=0x21000000u
BOARD_SRCS := ports/cortex-m/startup.c ports/cortex-m/cortex_m.c ports/cortex-m/systick.c ports/cortex-m/uart_cmsdk.c ports/cortex-m/flash_ram.c
BOARD_LINK_SRCS := ports/cortex-m/link_uart.c
BOARD_QEMU_MACHINE := mps2-an385
BOARD_QEMU_ARGS := -semihosting-config enable=on,target=native -icount shift=0
BOARD_PROBE_TARGET :=
