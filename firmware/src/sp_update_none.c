/* The update engine of a board without a store (sp_update.h): weak definitions that the real engine
 * (sp_update.c, library part UPDATE) replaces where it is linked. The device runs its factory model
 * only: MODEL_SLOTS QUERY answers a slot table with just the factory model, every other MODEL_*
 * request is NO_STORE (after the message's own BAD_INPUT checks, as on a board with a store), and
 * INFO's update flag stays clear. */
#include <string.h>

#include "sp_protocol.h"
#include "sp_update.h"

#define SP_WEAK __attribute__((weak))

SP_WEAK void sp_update_boot(void) {}

SP_WEAK int sp_update_poll(uint32_t now_ms)
{
    (void)now_ms;
    return 0;
}

SP_WEAK void sp_update_abandon(void) {}

SP_WEAK uint8_t sp_update_info_flags(void) { return 0u; }

SP_WEAK int sp_update_request(const sp_update_req *q, uint8_t *reply, size_t *reply_len, uint8_t *reply_type,
                              int16_t *detail)
{
    const uint8_t *p = q->payload;
    *detail = 0;
    *reply_len = 0;
    *reply_type = SP_MSG_SLOT_TABLE;
    if (q->type == SP_MSG_MODEL_SLOTS && p[0] > SP_UPDATE_OP_ROLLBACK) {
        *detail = SP_UPDATE_DETAIL_OP;
        return SP_PERR_BAD_INPUT;
    }
    if ((q->type == SP_MSG_MODEL_SLOTS && (p[1] != 0u || sp_get_u16(p + 2) != 0u)) ||
        (q->type == SP_MSG_MODEL_BEGIN && sp_get_u16(p + 2) != 0u)) {
        *detail = SP_UPDATE_DETAIL_RESERVED;
        return SP_PERR_BAD_INPUT;
    }
    if (!(q->type == SP_MSG_MODEL_SLOTS && p[0] == SP_UPDATE_OP_QUERY)) return SP_PERR_NO_STORE;
    if (q->streaming) {
        *detail = 5;
        return SP_PERR_UPDATE_STATE;
    }
    const sp_model_signature *sig = sp_model_signature_get();
    memset(reply, 0, SP_UPDATE_TABLE_SIZE); /* factory active, confirmed; no store, no key */
    reply[12] = 1u;                         /* the factory entry: valid, its kind and hash */
    reply[13] = sig->kind_id;
    memcpy(reply + 20, sig->hash, 32);
    *reply_len = SP_UPDATE_TABLE_SIZE;
    return 0;
}
