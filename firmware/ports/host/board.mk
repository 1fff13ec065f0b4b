# The host build (Linux, gcc or clang): the development, test and fuzzing target.
BOARD_DESCRIPTION := native Linux binary (gcc/clang); a monotonic microsecond counter
BOARD_KIND := host
BOARD_CORE := host
BOARD_ISA := host
BOARD_CYCLE_UNIT := us
BOARD_CPU_HZ := 0
BOARD_LINKS := pty tcp stdio
BOARD_SRCS := ports/host/port_host.c ports/host/flash_file.c
BOARD_LINK_SRCS := ports/host/link_pty.c ports/host/link_tcp.c ports/host/port_link.c
