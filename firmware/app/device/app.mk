# The device application: the protocol loop (docs/protocol.md) on any board, over the board's link
# (LINK: a UART on boards; pty/TCP/stdio on host, see ports/host/port_link.c).
APP_SRCS := main.c
APP_PARTS := KERNEL MODEL PROTOCOL DEVICE LINK
