# The device application: the protocol loop (docs/protocol.md) on any board, over the board's link
# (LINK: a UART on boards; pty/TCP/stdio on host, see ports/host/port_link.c).
#
# On a board with a flash store (its port links a flash driver, ports/*/flash_*.c: docs/hub.md) the
# model update engine comes with it (part UPDATE; `make ... PUBKEY=KEY.pub` builds the key in,
# firmware/update.mk); UPDATE_ENGINE=0 leaves it out. Elsewhere MODEL_* requests answer NO_STORE.
APP_SRCS := main.c
UPDATE_ENGINE ?= $(if $(filter ports/%/flash_file.c ports/%/flash_ram.c,$(BOARD_SRCS)),1,0)
APP_PARTS := KERNEL MODEL PROTOCOL DEVICE LINK $(if $(filter 1,$(UPDATE_ENGINE)),UPDATE)
include $(FW)/update.mk
