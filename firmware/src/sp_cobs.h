/* Consistent Overhead Byte Stuffing (docs/protocol.md section 2). Bounded, no allocation. */
#ifndef SP_COBS_H
#define SP_COBS_H

#include <stddef.h>
#include <stdint.h>

/* Worst-case encoded size of n bytes (without the 0x00 delimiter). */
#define SP_COBS_MAX_ENCODED(n) ((n) + ((n) + 253u) / 254u + 1u)

/* Encode src[0..n) into dst (capacity cap). Returns the encoded length (no 0x00 in it, delimiter
 * not written), or 0 when dst is too small. */
size_t sp_cobs_encode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap);

/* Decode src[0..n) (no delimiter) into dst (capacity cap). Returns the decoded length, or -1 for
 * invalid data (empty, a 0x00 inside, a code past the end) or when dst is too small. dst may equal
 * src (in-place decoding: the output never overtakes the input). */
long sp_cobs_decode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap);

#endif
