/* The model update engine: A/B slots, the boot state, MODEL_BEGIN / DATA / COMMIT / CONFIRM / SLOTS
 * (docs/protocol.md 3.12, docs/hub.md "Model slots and the boot state").
 *
 * A board with a flash store holds three models: the factory model compiled into the firmware and
 * two flash slots, A and B, each of which may hold a signed model image (codegen/image.py). The
 * boot state says which one is active, whether it is on trial, and what a trial falls back to. It
 * is a two-copy record in the BOOT_STATE region, written like the calibration record (sp_calstore.h):
 *
 *   magic "SPBS" (u32) | format 1 (u8) | active (u8: 0 factory, 1 A, 2 B) | state (u8: 0 confirmed,
 *   1 trial) | fallback (u8) | seq (u32) | confirm_timeout_s (u16) | flags (u8, bit 0: the last trial
 *   was rolled back, or the active slot failed its boot check) | 0 (u8) | CRC-16 (u16)
 *
 * little-endian, CRC-16/CCITT-FALSE over the 16 bytes before it, padded with 0xFF to the write unit,
 * then a commit unit of zeros written by a second, separate flash operation. Copy i lives in page i
 * of the region; a copy counts when magic, format, values, CRC and commit unit are right; of two, the
 * later seq wins (serial-number arithmetic). A write goes to the page of the copy that is not the
 * newest (erase, record, commit), so a power cut at any flash operation leaves the old state or the
 * new one. In the confirmed state fallback = active.
 *
 * A slot holds the image as it came: the 256-byte header at the slot's offset 0, the payload after
 * it. BEGIN erases only the pages the image needs and writes the header except its first write
 * unit (the magic); COMMIT writes that unit once length, payload SHA-512 and signature are checked,
 * and writes zeros over it again when a later check refuses the image. So a slot whose upload was
 * interrupted, abandoned or refused never carries a valid magic, and is "invalid" in the slot table.
 *
 * Without the update part (boards without a store: sources.mk part UPDATE is not linked) the weak
 * definitions of sp_update_none.c answer: no store, factory model only. */
#ifndef SP_UPDATE_H
#define SP_UPDATE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "sp_infer.h" /* sp_workspace */

/* The message sizes and field offsets (SP_UPDATE_*_SIZE, SP_READY_OFF_*, SP_ACK_OFF_*, SP_SLOTS_OFF_*,
 * SP_SLOT_ENTRY_OFF_*) are generated into sp_scheme.h from host/protocol.py's tables. */
#define SP_UPDATE_DEFAULT_TIMEOUT_S 30u

/* INFO flags bit 0 (SP_INFO_FLAG_MODEL_UPDATE, sp_scheme.h): this device takes model updates (it
 * has a store and the update part). */

/* slot numbers of the slot table, the boot state and MODEL_READY */
enum sp_update_model { SP_UPDATE_FACTORY = 0, SP_UPDATE_SLOT_A = 1, SP_UPDATE_SLOT_B = 2 };
enum sp_update_slot_op { SP_UPDATE_OP_QUERY = 0, SP_UPDATE_OP_FACTORY = 1, SP_UPDATE_OP_ROLLBACK = 2 };

/* slot table flags */
#define SP_UPDATE_TF_STORE       0x01u
#define SP_UPDATE_TF_KEY         0x02u
#define SP_UPDATE_TF_ROLLED_BACK 0x04u
#define SP_UPDATE_TF_UPLOAD      0x08u

/* BAD_INPUT details of the MODEL_* messages themselves (as CALIBRATE's, docs/protocol.md 3.11) */
#define SP_UPDATE_DETAIL_OP       101 /* MODEL_SLOTS: an unknown op */
#define SP_UPDATE_DETAIL_RESERVED 102 /* MODEL_SLOTS / MODEL_BEGIN: a reserved field is not 0 */

/* One MODEL_* request whose payload size the dispatcher has checked. */
typedef struct {
    uint8_t type; /* SP_MSG_MODEL_* */
    const uint8_t *payload;
    size_t len;
    bool streaming;   /* a stream (either mode) is running: every MODEL_* is UPDATE_STATE 5 */
    uint32_t now_ms;  /* the device's millisecond clock (sp_device_poll) */
    sp_workspace *ws; /* for the image's self-test vectors */
} sp_update_req;

/* Read the boot state and start the model it names: a trial found at boot falls back; the active
 * slot's header and payload SHA-512 are checked and the loader runs it; anything failing falls back
 * to the factory model. Call once at start-up, before sp_device_init (the dispatcher calls it on the
 * first MODEL_* request when the app did not). */
void sp_update_boot(void);
/* Answer one request: 0 with *reply_type and reply[0..*reply_len) filled, or an SP_PERR_* code
 * with *detail (docs/protocol.md 3.12, checks in its order). */
int sp_update_request(const sp_update_req *req, uint8_t *reply, size_t *reply_len, uint8_t *reply_type,
                      int16_t *detail);
/* The confirm timer: a trial not confirmed by its deadline falls back now. Returns 1 when the active
 * model changed. */
int sp_update_poll(uint32_t now_ms);
/* A RESET: an open upload is abandoned (its slot is then invalid). */
void sp_update_abandon(void);
/* INFO flags bits of the update engine (SP_INFO_FLAG_MODEL_UPDATE when it works on this board). */
uint8_t sp_update_info_flags(void);
/* Forget the engine's RAM state and run the factory model, as an MCU reset does; the next call boots
 * from the store again. For harnesses that reboot a device inside one process (the device fuzzer,
 * firmware/fuzz/device); sp_update.c only. */
void sp_update_reboot(void);

#endif /* SP_UPDATE_H */
