# The wire codecs behind a small C ABI for ctypes (tests/test_protocol_c.py compares them with the
# Python codec): make -C firmware TARGET=host APP=fuzz/codec_shim  ->  libcodec_shim.so
APP_KIND := shared
APP_SRCS := codec_shim.c
APP_PARTS := PROTOCOL
