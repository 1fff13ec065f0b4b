# The flash port exerciser (host boards): runs flash operations given on its command line against
# the port's store (sp_flash.h), so tests/test_update_flash.py checks the NOR rules and the
# power-cut hook of ports/host/flash_file.c through the real port code.
APP_SRCS := main.c
APP_PARTS :=
