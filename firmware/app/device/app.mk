# The device application: the protocol loop (docs/protocol.md) on any port. On the host target it
# adds the pty/TCP links (command-line flags of the binary, see main.c).
APP_SRCS := main.c
APP_PORT_SRCS := src/crc16.c src/cobs.c src/protocol.c src/protocol_device.c src/isotp.c src/slcan.c
ifeq ($(TARGET),host)
APP_PORT_SRCS += ports/host/link_pty.c ports/host/link_tcp.c
endif
APP_NEEDS_MODEL := 1
