# The in-process device: the real dispatcher (src/protocol_device.c), sp_infer and the model, built
# as a shared library for the host tool's inproc:// transport (host/transports/inproc.py), which
# drives it through ctypes. Host boards only; the link is a pair of in-memory byte buffers, so no
# LINK part (pty/TCP) is linked.
APP_KIND := shared
APP_SRCS := inproc.c
APP_PARTS := KERNEL MODEL PROTOCOL DEVICE
