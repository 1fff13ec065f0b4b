/* Ed25519 signature check of a model image header (docs/hub.md), on SUPERCOP's `ref` sources
 * fetched by firmware/third_party/fetch.sh (no curve arithmetic here). */
#ifndef SP_SIG_H
#define SP_SIG_H

#include <stdint.h>

#define SP_SIG_MSG_MAX 192u /* the longest message checked: an image header's signed bytes (152) */

/* 0 when sig (64 bytes) is pk's (32 bytes) Ed25519 signature of msg[0..len), else -1 (also for
 * len > SP_SIG_MSG_MAX). Static buffers: not reentrant. */
int sp_sig_verify(const uint8_t sig[64], const uint8_t *msg, uint32_t len, const uint8_t pk[32]);

#endif /* SP_SIG_H */
