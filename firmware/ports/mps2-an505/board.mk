# Arm MPS2+ FPGA image AN505: Cortex-M33 (ARMv8-M mainline with the DSP extension; the firmware runs
# in the Secure state it starts in), CMSDK APB UART0 at its Secure alias 0x50200000, 20 MHz SysTick (its SYSCLK);
# code in ZBT SSRAM1 (Secure alias 0x10000000), data in SSRAM2 (Secure alias 0x38000000). As qemu
# -M mps2-an505 emulates it: a build-and-measure target for the Cortex-M33 (docs/budget.md).
BOARD_DESCRIPTION := Arm MPS2+ AN505 (Cortex-M33), emulated by qemu mps2-an505
BOARD_KIND := cross
BOARD_CORE := cortex-m33
BOARD_ISA := armv8m.main
BOARD_CPU_FLAGS := -mcpu=cortex-m33 -mthumb
BOARD_FLOAT_ABI := soft
BOARD_FPU :=
BOARD_CYCLE_UNIT := cpu
BOARD_CPU_HZ := 20000000
BOARD_FLASH_ORIGIN := 0x10000000
BOARD_FLASH_SIZE := 4194304
BOARD_RAM_ORIGIN := 0x38000000
BOARD_RAM_SIZE := 2097152
BOARD_LDSCRIPT := ports/cortex-m/cortex_m.ld
BOARD_LINKS := uart
BOARD_UART := UART0 0x50200000
# the wait for input sleeps (ports/cortex-m/uart_cmsdk.c): UART0 RX is FPGA interrupt 0 = NVIC IRQ 32
# (the SSE-200 has 32 of its own), TIMER0 of the SSE-200 (Secure alias 0x50000000) IRQ 3
BOARD_CFLAGS := -DSP_UART_CMSDK_BASE=0x50200000u -DSP_UART_RX_IRQ=32 -DSP_WAKE_TIMER_BASE=0x50000000u \
                -DSP_WAKE_TIMER_IRQ=3
BOARD_SRCS := ports/cortex-m/startup.c ports/cortex-m/cortex_m.c ports/cortex-m/systick.c ports/cortex-m/uart_cmsdk.c
BOARD_LINK_SRCS := ports/cortex-m/link_uart.c
BOARD_QEMU_MACHINE := mps2-an505
BOARD_QEMU_ARGS := -semihosting-config enable=on,target=native -icount shift=0
BOARD_PROBE_TARGET :=
