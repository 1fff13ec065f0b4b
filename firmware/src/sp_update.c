/* The model update engine (sp_update.h has the boot-state and slot formats; docs/protocol.md 3.12
 * the messages, their checks and their order). No allocation: one static engine, two static loaded
 * models (one per slot: the slot being written is never the active one nor its fallback, so the
 * descriptors that run stay untouched while the other slot is loaded and tested). */
#include "sp_update.h"

#include <string.h>

#include "sha512.h" /* SUPERCOP ref: crypto_hash_sha512 (fetched, firmware/third_party/fetch.sh) */
#include "sp_crc16.h"
#include "sp_flash.h"
#include "sp_image.h"
#include "sp_protocol.h"
#include "sp_pubkey.h" /* generated into the build folder (firmware/update.mk): the key, or SP_PUBKEY_NONE */
#include "sp_sig.h"

#define BS_MAGIC       0x53425053u /* "SPBS" */
#define BS_FORMAT      1u
#define BS_BODY        16u /* the bytes before the CRC */
#define BS_SIZE        (BS_BODY + 2u)
#define MAX_UNIT       16u /* largest write unit the engine supports */
#define STATE_CONFIRM  0u
#define STATE_TRIAL    1u
#define BS_ROLLED_BACK 1u /* boot-state flag bit 0 */

#define SLOT_EMPTY   0u
#define SLOT_VALID   1u
#define SLOT_INVALID 2u

#define IMG_SIGNED_LEN 152u /* header bytes 0..151 are signed */
#define IMG_SHA_OFF    88u
#define IMG_SIG_OFF    152u

typedef struct {
    uint8_t active, state, fallback, flags;
    uint16_t timeout_s;
    uint32_t seq;
} boot_state;

typedef struct {
    bool known; /* the fields below are up to date (computed lazily: it costs a SHA-512) */
    uint8_t status, kind;
    uint32_t payload_len;
    uint8_t hash[32];
} slot_info;

static struct {
    bool booted, store;
    boot_state bs;
    uint32_t deadline_ms; /* of the trial, on the device clock */
    bool deadline_set;
    uint8_t factory_kind;
    uint8_t factory_hash[32];
    slot_info slots[2];
    /* the open upload */
    bool open;
    uint8_t target;
    uint16_t timeout_s;
    uint32_t payload_len, next, fill;
    uint8_t unit[MAX_UNIT];
    uint8_t hdr[SP_IMAGE_HEADER_SIZE];
} U;

static sp_loaded_model loaded[2]; /* slot A, slot B */

static uint32_t round_up(uint32_t n, uint32_t unit) { return (n + unit - 1u) / unit * unit; }

static bool have_key(void)
{
#ifdef SP_PUBKEY_NONE
    return false;
#else
    return true;
#endif
}

/* ---------------------------------------------------------------------------------- store */

static int region_ok(enum sp_flash_region r, sp_flash_region_info *info)
{
    if (sp_port_flash_region(r, info) != SP_FLASH_OK) return SP_FLASH_E_NONE;
    const uint32_t u = info->write_unit;
    if (u == 0u || u > MAX_UNIT || (u & (u - 1u)) != 0u || info->page_size == 0u) return SP_FLASH_E_NONE;
    return SP_FLASH_OK;
}

/* A store the engine can use: two slots that each hold at least a header, memory-mapped (the loader
 * runs a model out of its slot), and a boot-state region of two pages that fit a record. */
static bool store_usable(void)
{
    sp_flash_region_info a, b, s;
    if (region_ok(SP_FLASH_REGION_SLOT_A, &a) || region_ok(SP_FLASH_REGION_SLOT_B, &b) ||
        region_ok(SP_FLASH_REGION_BOOT_STATE, &s)) {
        return false;
    }
    return a.size > SP_IMAGE_HEADER_SIZE && b.size > SP_IMAGE_HEADER_SIZE && s.size >= 2u * s.page_size &&
           round_up(BS_SIZE, s.write_unit) + s.write_unit <= s.page_size && sp_port_flash_map(a.offset) != NULL &&
           sp_port_flash_map(b.offset) != NULL;
}

static void slot_region(uint8_t slot, sp_flash_region_info *info)
{
    (void)sp_port_flash_region(slot == SP_UPDATE_SLOT_A ? SP_FLASH_REGION_SLOT_A : SP_FLASH_REGION_SLOT_B, info);
}

/* ---------------------------------------------------------------------------------- boot state */

static int bs_read_copy(const sp_flash_region_info *info, unsigned i, boot_state *out)
{
    uint8_t buf[BS_SIZE + 2u * MAX_UNIT];
    const uint32_t base = info->offset + i * info->page_size;
    const uint32_t commit = round_up(BS_SIZE, info->write_unit);
    int rc = sp_port_flash_read(base, buf, commit + info->write_unit);
    if (rc != SP_FLASH_OK) return rc;
    if (sp_get_u32(buf) != BS_MAGIC || buf[4] != BS_FORMAT || buf[5] > 2u || buf[6] > 1u || buf[7] > 2u ||
        (buf[14] & ~BS_ROLLED_BACK) != 0u || buf[15] != 0u || sp_crc16(buf, BS_BODY) != sp_get_u16(buf + BS_BODY)) {
        return 0;
    }
    for (uint32_t k = 0; k < info->write_unit; k++) {
        if (buf[commit + k] != 0u) return 0; /* written, but its commit was not (or was torn) */
    }
    out->active = buf[5];
    out->state = buf[6];
    out->fallback = buf[7];
    out->seq = sp_get_u32(buf + 8);
    out->timeout_s = sp_get_u16(buf + 12);
    out->flags = buf[14];
    return 1;
}

/* The newest copy: its index, or -1 for none (then *out is the factory default). */
static int bs_newest(const sp_flash_region_info *info, boot_state *out)
{
    boot_state r[2];
    int ok[2];
    for (unsigned i = 0; i < 2u; i++) {
        ok[i] = bs_read_copy(info, i, &r[i]) == 1;
    }
    int best = -1;
    if (ok[0] && ok[1]) {
        best = (int32_t)(r[1].seq - r[0].seq) > 0 ? 1 : 0;
    } else if (ok[0] || ok[1]) {
        best = ok[0] ? 0 : 1;
    }
    if (best >= 0) {
        *out = r[best];
    } else {
        memset(out, 0, sizeof *out); /* no record: the factory model, confirmed, seq 0 */
    }
    return best;
}

/* Store *bs with seq = newest + 1 (bs->seq is set on success). 0 or an sp_flash code. */
static int bs_save(boot_state *bs)
{
    sp_flash_region_info info;
    int rc = region_ok(SP_FLASH_REGION_BOOT_STATE, &info);
    if (rc != SP_FLASH_OK) return rc;
    boot_state cur;
    const int best = bs_newest(&info, &cur);
    const uint32_t seq = cur.seq + 1u;
    const uint32_t base = info.offset + (best == 0 ? 1u : 0u) * info.page_size;
    const uint32_t commit = round_up(BS_SIZE, info.write_unit);
    uint8_t buf[BS_SIZE + MAX_UNIT];
    memset(buf, 0xFF, sizeof buf);
    sp_put_u32(buf, BS_MAGIC);
    buf[4] = (uint8_t)BS_FORMAT;
    buf[5] = bs->active;
    buf[6] = bs->state;
    buf[7] = bs->fallback;
    sp_put_u32(buf + 8, seq);
    sp_put_u16(buf + 12, bs->timeout_s);
    buf[14] = bs->flags;
    buf[15] = 0u;
    sp_put_u16(buf + BS_BODY, sp_crc16(buf, BS_BODY));
    rc = sp_port_flash_erase(base);
    if (rc == SP_FLASH_OK) rc = sp_port_flash_write(base, buf, commit);
    if (rc == SP_FLASH_OK) {
        uint8_t zero[MAX_UNIT];
        memset(zero, 0, sizeof zero);
        rc = sp_port_flash_write(base + commit, zero, info.write_unit);
    }
    if (rc == SP_FLASH_OK) bs->seq = seq;
    return rc;
}

/* ---------------------------------------------------------------------------------- slots */

static bool all_erased(const uint8_t *p, uint32_t n)
{
    for (uint32_t i = 0; i < n; i++) {
        if (p[i] != 0xFFu) return false;
    }
    return true;
}

/* Check a slot as boot does: header (sp_image_check_header) and payload SHA-512; not the signature,
 * which was checked at COMMIT and costs ~29 M instructions. Fills U.slots[slot - 1]. */
static const slot_info *slot_check(uint8_t slot)
{
    slot_info *s = &U.slots[slot - 1u];
    sp_flash_region_info info;
    slot_region(slot, &info);
    const uint8_t *img = sp_port_flash_map(info.offset);
    memset(s, 0, sizeof *s);
    s->known = true;
    sp_image_header h;
    if (img == NULL || all_erased(img, SP_IMAGE_HEADER_SIZE)) {
        s->status = img == NULL ? SLOT_INVALID : SLOT_EMPTY;
        return s;
    }
    s->status = SLOT_INVALID;
    if (sp_image_check_header(img, info.size, &h, NULL) != 0) return s;
    uint8_t digest[64];
    crypto_hash_sha512(digest, img + SP_IMAGE_HEADER_SIZE, h.payload_len);
    if (memcmp(digest, img + IMG_SHA_OFF, sizeof digest) != 0) return s;
    s->status = SLOT_VALID;
    s->kind = h.kind;
    s->payload_len = h.payload_len;
    memcpy(s->hash, h.hash, sizeof s->hash);
    return s;
}

static const slot_info *slot_get(uint8_t slot)
{
    const slot_info *s = &U.slots[slot - 1u];
    return s->known ? s : slot_check(slot);
}

static void slot_mark_invalid(uint8_t slot)
{
    slot_info *s = &U.slots[slot - 1u];
    memset(s, 0, sizeof *s);
    s->known = true;
    s->status = SLOT_INVALID;
}

/* Select a model: the factory one, or a slot whose loaded descriptors are valid. */
static void select_model(uint8_t which) { sp_model_select(which == SP_UPDATE_FACTORY ? NULL : &loaded[which - 1u]); }

/* Boot-time start of a slot: check it, load it, select it. 0 or an SP_PERR code. */
static int start_slot(uint8_t slot)
{
    if (slot_check(slot)->status != SLOT_VALID) return SP_PERR_IMAGE_HASH;
    sp_flash_region_info info;
    slot_region(slot, &info);
    int16_t detail = 0;
    int rc = sp_image_load(sp_port_flash_map(info.offset), info.size, &loaded[slot - 1u], &detail);
    if (rc != 0) return rc;
    select_model(slot);
    return 0;
}

/* ---------------------------------------------------------------------------------- boot */

void sp_update_boot(void)
{
    if (U.booted) return;
    U.booted = true;
    const sp_model_signature *f = sp_model_signature_get(); /* nothing is selected yet: the factory */
    U.factory_kind = f->kind_id;
    memcpy(U.factory_hash, f->hash, sizeof U.factory_hash);
    U.store = store_usable();
    if (!U.store) return;
    sp_flash_region_info info;
    (void)region_ok(SP_FLASH_REGION_BOOT_STATE, &info);
    (void)bs_newest(&info, &U.bs);
    boot_state want = U.bs;
    bool changed = false;
    if (want.state == STATE_TRIAL) { /* a trial interrupted by a reset or power loss */
        want.active = want.fallback;
        want.state = STATE_CONFIRM;
        want.flags |= BS_ROLLED_BACK;
        changed = true;
    }
    want.fallback = want.active;
    if (want.active != SP_UPDATE_FACTORY && start_slot(want.active) != 0) {
        want.active = SP_UPDATE_FACTORY; /* the slot is damaged: the factory model */
        want.fallback = SP_UPDATE_FACTORY;
        want.flags |= BS_ROLLED_BACK;
        changed = true;
    }
    if (changed) {
        (void)bs_save(&want); /* if this fails, the next boot decides the same way */
    }
    U.bs = want;
}

void sp_update_reboot(void)
{
    memset(&U, 0, sizeof U);
    select_model(SP_UPDATE_FACTORY);
}

/* ---------------------------------------------------------------------------------- replies */

static void put_entry(uint8_t *e, uint8_t status, uint8_t kind, uint32_t len, const uint8_t *hash)
{
    e[SP_SLOT_ENTRY_OFF_STATUS] = status;
    e[SP_SLOT_ENTRY_OFF_KIND] = kind;
    sp_put_u32(e + SP_SLOT_ENTRY_OFF_PAYLOAD_LENGTH, len);
    if (hash != NULL) memcpy(e + SP_SLOT_ENTRY_OFF_MODEL_HASH, hash, SP_SLOT_ENTRY_LEN_MODEL_HASH);
}

static size_t slot_table(uint8_t *out, uint32_t now_ms)
{
    memset(out, 0, SP_UPDATE_TABLE_SIZE);
    out[SP_SLOTS_OFF_ACTIVE] = U.bs.active;
    out[SP_SLOTS_OFF_STATE] = U.bs.state;
    out[SP_SLOTS_OFF_FALLBACK] = U.bs.state == STATE_TRIAL ? U.bs.fallback : U.bs.active;
    out[SP_SLOTS_OFF_FLAGS] = (uint8_t)((U.store ? SP_UPDATE_TF_STORE : 0u) | (have_key() ? SP_UPDATE_TF_KEY : 0u) |
                                        ((U.bs.flags & BS_ROLLED_BACK) ? SP_UPDATE_TF_ROLLED_BACK : 0u) |
                                        (U.open ? SP_UPDATE_TF_UPLOAD : 0u));
    if (U.bs.state == STATE_TRIAL && U.deadline_set) {
        const int32_t left = (int32_t)(U.deadline_ms - now_ms);
        sp_put_u32(out + SP_SLOTS_OFF_CONFIRM_MS_LEFT, left > 0 ? (uint32_t)left : 0u);
    }
    sp_put_u32(out + SP_SLOTS_OFF_BOOT_COUNT, U.bs.seq);
    put_entry(out + SP_SLOTS_OFF_FACTORY, SLOT_VALID, U.factory_kind, 0u, U.factory_hash);
    for (uint8_t slot = SP_UPDATE_SLOT_A; U.store && slot <= SP_UPDATE_SLOT_B; slot++) {
        const slot_info *s = slot_get(slot);
        put_entry(out + (slot == SP_UPDATE_SLOT_A ? SP_SLOTS_OFF_SLOT_A : SP_SLOTS_OFF_SLOT_B), s->status, s->kind,
                  s->payload_len, s->status == SLOT_VALID ? s->hash : NULL);
    }
    return SP_UPDATE_TABLE_SIZE;
}

/* ---------------------------------------------------------------------------------- trial */

/* End the trial: back to its fallback (whose descriptors are still loaded: its slot was not
 * written since it was active). The switch happens even when the boot state cannot be written:
 * that record still says "trial", which falls back at the next boot. */
static int fall_back(void)
{
    boot_state want = U.bs;
    want.active = U.bs.fallback;
    want.fallback = U.bs.fallback;
    want.state = STATE_CONFIRM;
    want.flags |= BS_ROLLED_BACK;
    const int rc = bs_save(&want);
    select_model(want.active);
    U.bs = want;
    U.deadline_set = false;
    return rc;
}

int sp_update_poll(uint32_t now_ms)
{
    if (U.bs.state != STATE_TRIAL || !U.deadline_set || (int32_t)(now_ms - U.deadline_ms) < 0) return 0;
    (void)fall_back();
    return 1;
}

/* ---------------------------------------------------------------------------------- upload */

void sp_update_abandon(void)
{
    if (U.open) slot_mark_invalid(U.target); /* its magic was never written */
    U.open = false;
}

static uint8_t pick_target(void)
{
    if (U.bs.active == SP_UPDATE_SLOT_A) return SP_UPDATE_SLOT_B;
    if (U.bs.active == SP_UPDATE_SLOT_B) return SP_UPDATE_SLOT_A;
    /* the factory model is active: a slot that holds no valid image, else A */
    return (slot_get(SP_UPDATE_SLOT_A)->status == SLOT_VALID && slot_get(SP_UPDATE_SLOT_B)->status != SLOT_VALID)
               ? SP_UPDATE_SLOT_B
               : SP_UPDATE_SLOT_A;
}

static int on_begin(const sp_update_req *q, uint8_t *reply, size_t *reply_len, int16_t *detail)
{
    const uint8_t *hdr = q->payload + 4;
    sp_update_abandon(); /* a new BEGIN abandons an open upload, whatever its outcome */
    const uint8_t target = pick_target();
    sp_flash_region_info info;
    slot_region(target, &info);
    sp_image_header h;
    int rc = sp_image_check_header(hdr, info.size, &h, detail);
    if (rc != 0) return rc;
    if ((h.flags & SP_IMAGE_FLAG_SIGNED) == 0u) return SP_PERR_IMAGE_UNSIGNED;
    if (U.bs.state == STATE_TRIAL) {
        *detail = 1;
        return SP_PERR_UPDATE_STATE;
    }
    const uint32_t u = info.write_unit;
    const uint32_t end = round_up(SP_IMAGE_HEADER_SIZE + h.payload_len, info.page_size);
    slot_mark_invalid(target);
    for (uint32_t off = 0; off < end; off += info.page_size) {
        rc = sp_port_flash_erase(info.offset + off);
        if (rc != SP_FLASH_OK) break;
    }
    if (rc == SP_FLASH_OK) rc = sp_port_flash_write(info.offset + u, hdr + u, SP_IMAGE_HEADER_SIZE - u);
    if (rc != SP_FLASH_OK) {
        *detail = (int16_t)rc;
        return SP_PERR_STORE_FAILED;
    }
    memcpy(U.hdr, hdr, sizeof U.hdr);
    const uint16_t t = sp_get_u16(q->payload);
    U.timeout_s = t != 0u ? t : (uint16_t)SP_UPDATE_DEFAULT_TIMEOUT_S;
    U.target = target;
    U.payload_len = h.payload_len;
    U.next = 0;
    U.fill = 0;
    U.open = true;
    reply[SP_READY_OFF_SLOT] = target;
    reply[SP_READY_OFF_RESERVED] = 0;
    sp_put_u16(reply + SP_READY_OFF_MAX_CHUNK, (uint16_t)SP_UPDATE_MAX_CHUNK);
    sp_put_u32(reply + SP_READY_OFF_PAYLOAD_LENGTH, h.payload_len);
    *reply_len = SP_UPDATE_READY_SIZE;
    return 0;
}

/* Append n payload bytes at U.next: whole write units straight from the request, a partial unit
 * into U.unit until it is complete (the write unit is per board; a chunk need not be a multiple). */
static int append(const uint8_t *data, uint32_t n)
{
    sp_flash_region_info info;
    slot_region(U.target, &info);
    const uint32_t u = info.write_unit;
    const uint32_t base = info.offset + SP_IMAGE_HEADER_SIZE;
    while (n > 0u) {
        if (U.fill > 0u || n < u) {
            uint32_t take = u - U.fill < n ? u - U.fill : n;
            memcpy(U.unit + U.fill, data, take);
            U.fill += take;
            U.next += take;
            data += take;
            n -= take;
            if (U.fill == u) {
                int rc = sp_port_flash_write(base + U.next - u, U.unit, u);
                if (rc != SP_FLASH_OK) return rc;
                U.fill = 0;
            }
        } else {
            const uint32_t bulk = n - n % u;
            int rc = sp_port_flash_write(base + U.next, data, bulk);
            if (rc != SP_FLASH_OK) return rc;
            U.next += bulk;
            data += bulk;
            n -= bulk;
        }
    }
    return SP_FLASH_OK;
}

static void ack(uint8_t *reply, size_t *reply_len)
{
    sp_put_u32(reply + SP_ACK_OFF_NEXT_OFFSET, U.next);
    sp_put_u32(reply + SP_ACK_OFF_PAYLOAD_LENGTH, U.payload_len);
    *reply_len = SP_UPDATE_ACK_SIZE;
}

static int on_data(const sp_update_req *q, uint8_t *reply, size_t *reply_len, int16_t *detail)
{
    if (!U.open) return SP_PERR_NOT_UPDATING;
    const uint32_t off = sp_get_u32(q->payload);
    const uint32_t n = (uint32_t)q->len - SP_UPDATE_DATA_HEADER;
    if (off <= U.next && n <= U.next - off) { /* a repeat: the host lost an ACK */
        ack(reply, reply_len);
        return 0;
    }
    if (off != U.next || n > U.payload_len - U.next) {
        sp_update_abandon();
        return SP_PERR_UPDATE_OFFSET;
    }
    int rc = append(q->payload + SP_UPDATE_DATA_HEADER, n);
    if (rc != SP_FLASH_OK) {
        sp_update_abandon();
        *detail = (int16_t)rc;
        return SP_PERR_STORE_FAILED;
    }
    ack(reply, reply_len);
    return 0;
}

/* COMMIT's checks up to the signature, on the bytes in the slot. 0 or an SP_PERR code. */
static int commit_checks(const sp_flash_region_info *info, const uint8_t *img, int16_t *detail)
{
    if (U.next < U.payload_len) {
        const uint32_t missing = U.payload_len - U.next;
        *detail = (int16_t)(missing > 32767u ? 32767u : missing);
        return SP_PERR_IMAGE_INCOMPLETE;
    }
    const uint32_t u = info->write_unit;
    int rc = SP_FLASH_OK;
    if (U.fill > 0u) { /* the last partial write unit, padded with erased bytes */
        memset(U.unit + U.fill, 0xFF, u - U.fill);
        rc = sp_port_flash_write(info->offset + SP_IMAGE_HEADER_SIZE + U.next - U.fill, U.unit, u);
        U.fill = 0;
    }
    if (rc == SP_FLASH_OK && memcmp(img + u, U.hdr + u, SP_IMAGE_HEADER_SIZE - u) != 0) {
        rc = SP_FLASH_E_IO; /* the header did not stay as written */
    }
    if (rc != SP_FLASH_OK) {
        *detail = (int16_t)rc;
        return SP_PERR_STORE_FAILED;
    }
    uint8_t digest[64];
    crypto_hash_sha512(digest, img + SP_IMAGE_HEADER_SIZE, U.payload_len);
    if (memcmp(digest, U.hdr + IMG_SHA_OFF, sizeof digest) != 0) return SP_PERR_IMAGE_HASH;
    bool zero = true;
    for (uint32_t i = 0; i < 64u; i++) zero = zero && U.hdr[IMG_SIG_OFF + i] == 0u;
    if (zero) return SP_PERR_IMAGE_UNSIGNED;
#ifdef SP_PUBKEY_NONE
    *detail = 2;
    return SP_PERR_IMAGE_SIGNATURE;
#else
    if (sp_sig_verify(U.hdr + IMG_SIG_OFF, U.hdr, IMG_SIGNED_LEN, sp_pubkey) != 0) {
        *detail = 1;
        return SP_PERR_IMAGE_SIGNATURE;
    }
    return 0;
#endif
}

static int on_commit(const sp_update_req *q, uint8_t *reply, size_t *reply_len, int16_t *detail)
{
    if (!U.open) return SP_PERR_NOT_UPDATING;
    const uint8_t target = U.target;
    sp_flash_region_info info;
    slot_region(target, &info);
    const uint8_t *img = sp_port_flash_map(info.offset);
    int rc = commit_checks(&info, img, detail);
    bool magic = false;
    if (rc == 0) { /* the slot's commit: its first write unit, the magic */
        const int w = sp_port_flash_write(info.offset, U.hdr, info.write_unit);
        magic = w == SP_FLASH_OK;
        if (w != SP_FLASH_OK) {
            *detail = (int16_t)w;
            rc = SP_PERR_STORE_FAILED;
        }
    }
    sp_loaded_model *m = &loaded[target - 1u];
    if (rc == 0) rc = sp_image_load(img, info.size, m, detail);
    if (rc == 0) rc = sp_image_selftest(m, q->ws, detail);
    boot_state want = U.bs;
    if (rc == 0) {
        want.active = target;
        want.state = STATE_TRIAL;
        want.fallback = U.bs.active;
        want.timeout_s = U.timeout_s;
        const int w = bs_save(&want);
        if (w != SP_FLASH_OK) {
            *detail = (int16_t)w;
            rc = SP_PERR_STORE_FAILED;
        }
    }
    if (rc != 0) {
        if (magic) {
            uint8_t zero[MAX_UNIT];
            memset(zero, 0, sizeof zero);
            (void)sp_port_flash_write(info.offset, zero, info.write_unit); /* the refused image is invalid */
        }
        sp_update_abandon();
        return rc;
    }
    U.open = false;
    U.bs = want;
    U.deadline_ms = q->now_ms + 1000u * (uint32_t)U.timeout_s;
    U.deadline_set = true;
    slot_info *s = &U.slots[target - 1u]; /* checked above: no second SHA-512 of the slot */
    s->known = true;
    s->status = SLOT_VALID;
    s->kind = m->header.kind;
    s->payload_len = m->header.payload_len;
    memcpy(s->hash, m->header.hash, sizeof s->hash);
    select_model(target);
    *reply_len = slot_table(reply, q->now_ms);
    return 0;
}

static int on_confirm(const sp_update_req *q, uint8_t *reply, size_t *reply_len, int16_t *detail)
{
    if (U.bs.state != STATE_TRIAL) {
        *detail = 2;
        return SP_PERR_UPDATE_STATE;
    }
    if (memcmp(q->payload, loaded[U.bs.active - 1u].header.hash, 32) != 0) {
        *detail = 3;
        return SP_PERR_UPDATE_STATE;
    }
    boot_state want = U.bs;
    want.state = STATE_CONFIRM;
    want.fallback = want.active;
    want.flags &= (uint8_t)~BS_ROLLED_BACK;
    const int rc = bs_save(&want);
    if (rc != SP_FLASH_OK) {
        *detail = (int16_t)rc;
        return SP_PERR_STORE_FAILED; /* still on trial */
    }
    U.bs = want;
    U.deadline_set = false;
    *reply_len = slot_table(reply, q->now_ms);
    return 0;
}

static int on_slots(const sp_update_req *q, uint8_t *reply, size_t *reply_len, int16_t *detail)
{
    const uint8_t op = q->payload[0];
    if (op == SP_UPDATE_OP_FACTORY) {
        boot_state want = U.bs;
        want.active = SP_UPDATE_FACTORY;
        want.fallback = SP_UPDATE_FACTORY;
        want.state = STATE_CONFIRM;
        const int rc = bs_save(&want);
        if (rc != SP_FLASH_OK) {
            *detail = (int16_t)rc;
            return SP_PERR_STORE_FAILED;
        }
        U.bs = want;
        U.deadline_set = false;
        select_model(SP_UPDATE_FACTORY);
    } else if (op == SP_UPDATE_OP_ROLLBACK) {
        if (U.bs.state != STATE_TRIAL) {
            *detail = 4;
            return SP_PERR_UPDATE_STATE;
        }
        const int rc = fall_back();
        if (rc != SP_FLASH_OK) {
            *detail = (int16_t)rc;
            return SP_PERR_STORE_FAILED; /* switched all the same; the record still says trial */
        }
    }
    *reply_len = slot_table(reply, q->now_ms);
    return 0;
}

/* ---------------------------------------------------------------------------------- requests */

uint8_t sp_update_info_flags(void)
{
    sp_update_boot();
    return U.store ? (uint8_t)SP_INFO_FLAG_MODEL_UPDATE : 0u;
}

/* The checks every MODEL_* request shares, after its size (the dispatcher's): the message's own
 * fields (SLOTS op 101, reserved fields 102: BAD_INPUT), a store (NO_STORE; SLOTS QUERY answers
 * without one), a running stream (UPDATE_STATE 5, which abandons an open upload like every refusal
 * of DATA / COMMIT); then the request's own checks. */
int sp_update_request(const sp_update_req *q, uint8_t *reply, size_t *reply_len, uint8_t *reply_type, int16_t *detail)
{
    sp_update_boot();
    *detail = 0;
    *reply_len = 0;
    *reply_type = q->type == SP_MSG_MODEL_BEGIN  ? (uint8_t)SP_MSG_MODEL_READY
                  : q->type == SP_MSG_MODEL_DATA ? (uint8_t)SP_MSG_MODEL_ACK
                                                 : (uint8_t)SP_MSG_SLOT_TABLE;
    const uint8_t *p = q->payload;
    if (q->type == SP_MSG_MODEL_SLOTS && p[0] > SP_UPDATE_OP_ROLLBACK) {
        *detail = SP_UPDATE_DETAIL_OP;
        return SP_PERR_BAD_INPUT;
    }
    if ((q->type == SP_MSG_MODEL_SLOTS && (p[1] != 0u || sp_get_u16(p + 2) != 0u)) ||
        (q->type == SP_MSG_MODEL_BEGIN && sp_get_u16(p + 2) != 0u)) {
        *detail = SP_UPDATE_DETAIL_RESERVED;
        return SP_PERR_BAD_INPUT;
    }
    if (!U.store && !(q->type == SP_MSG_MODEL_SLOTS && p[0] == SP_UPDATE_OP_QUERY)) return SP_PERR_NO_STORE;
    if (q->streaming) {
        if (q->type == SP_MSG_MODEL_DATA || q->type == SP_MSG_MODEL_COMMIT) sp_update_abandon();
        *detail = 5;
        return SP_PERR_UPDATE_STATE;
    }
    switch (q->type) {
    case SP_MSG_MODEL_BEGIN: return on_begin(q, reply, reply_len, detail);
    case SP_MSG_MODEL_DATA: return on_data(q, reply, reply_len, detail);
    case SP_MSG_MODEL_COMMIT: return on_commit(q, reply, reply_len, detail);
    case SP_MSG_MODEL_CONFIRM: return on_confirm(q, reply, reply_len, detail);
    default: return on_slots(q, reply, reply_len, detail);
    }
}
