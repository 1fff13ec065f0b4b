/* COBS encoder/decoder. Every loop is bounded by its input length; every write is bounds-checked. */
#include "sp_cobs.h"

size_t sp_cobs_encode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap)
{
    size_t out = 1;     /* next write position */
    size_t code_at = 0; /* position of the pending code byte */
    uint8_t code = 1;
    if (cap == 0) {
        return 0;
    }
    for (size_t i = 0; i < n; i++) {
        if (src[i] == 0) {
            dst[code_at] = code;
            code_at = out++;
            code = 1;
            if (out > cap) {
                return 0;
            }
        } else {
            if (out >= cap) {
                return 0;
            }
            dst[out++] = src[i];
            code++;
            if (code == 0xFF) {
                dst[code_at] = code;
                code_at = out++;
                code = 1;
                if (out > cap && i + 1 < n) {
                    return 0;
                }
            }
        }
    }
    /* A trailing 0xFF block ends the data: the pending empty block is not written when the last
     * block was exactly 254 bytes and nothing follows (both forms decode the same; we keep it
     * simple and always close the final block). */
    if (code_at >= cap) {
        return 0;
    }
    dst[code_at] = code;
    return out;
}

long sp_cobs_decode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap)
{
    size_t in = 0;
    size_t out = 0;
    if (n == 0) {
        return -1;
    }
    while (in < n) {
        uint8_t code = src[in];
        if (code == 0) {
            return -1;
        }
        size_t end = in + code;
        if (end > n) {
            return -1;
        }
        in++;
        while (in < end) {
            uint8_t b = src[in++];
            if (b == 0 || out >= cap) {
                return -1;
            }
            dst[out++] = b;
        }
        if (code < 0xFF && in < n) {
            if (out >= cap) {
                return -1;
            }
            dst[out++] = 0;
        }
    }
    return (long)out;
}
