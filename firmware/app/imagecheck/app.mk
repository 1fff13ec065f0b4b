# The model loader exerciser (src/sp_image.h): loads the model images in flash slots A and B, runs
# their self-tests and test vectors bit for bit, switches between them and the factory model, and
# prints key=value lines (tests/test_update_loader.py). Host boards add `--files F...` (one load and
# self-test per image file, for malformed-image tests under ASan/UBSan).
# sp_flash_none.c: the weak "no store" flash port, for boards without one (no slots to load)
APP_SRCS := main.c $(if $(filter host,$(BOARD_KIND)),files_host.c,files_none.c) ../../src/sp_flash_none.c
APP_PARTS := KERNEL MODEL
