# Golden-vector check: runs sp_infer on MODEL_DIR/sp_golden_vectors.h and compares bit for bit.
APP_SRCS := main.c
APP_PARTS := KERNEL MODEL
