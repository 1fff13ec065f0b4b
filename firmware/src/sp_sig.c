/* sp_sig.h on SUPERCOP ref: crypto_sign_open takes the signed message sm = sig || msg and a
 * scratch buffer as long as sm (it hashes R || pk || msg there, RFC 8032 section 5.1.7), so both
 * live here in static RAM of SP_SIG_MSG_MAX + 64 bytes each. */
#include <string.h>

#include "crypto_sign.h"
#include "sp_sig.h"

static unsigned char sm[SP_SIG_MSG_MAX + 64u];
static unsigned char scratch[SP_SIG_MSG_MAX + 64u];

int sp_sig_verify(const uint8_t sig[64], const uint8_t *msg, uint32_t len, const uint8_t pk[32])
{
    if (len > SP_SIG_MSG_MAX) return -1;
    memcpy(sm, sig, 64u);
    memcpy(sm + 64u, msg, len);
    unsigned long long mlen = 0;
    return crypto_sign_open(scratch, &mlen, sm, (unsigned long long)len + 64u, pk) == 0 ? 0 : -1;
}
