/* N-pose calibration on the device: the one-pass window, the mount estimate, the input transform
 * (sp_calib_device.h; golden model codegen/golden_calib.py, operation for operation). */
#include "sp_calib_device.h"

#include <string.h>

#include "sp_fixed.h"
#include "sp_infer.h"

static void identity(int16_t q[4])
{
    q[0] = (int16_t)SP_Q_ONE;
    q[1] = q[2] = q[3] = 0;
}

static void use_record(sp_calib *c, const sp_cal_record *r)
{
    c->calibrated = r->calibrated;
    c->persistent = true;
    c->seq = r->seq;
    c->frames = r->calibrated ? r->frames : 0u;
    c->motion_q14 = r->calibrated ? r->motion_q14 : 0u;
    memcpy(c->mounts, r->mounts, sizeof c->mounts);
}

void sp_calib_init(sp_calib *c, uint8_t n_sensors)
{
    memset(c, 0, sizeof *c);
    c->n_sensors = n_sensors > SP_PROTO_MAX_SENSORS ? (uint8_t)SP_PROTO_MAX_SENSORS : n_sensors;
    for (unsigned s = 0; s < SP_PROTO_MAX_SENSORS; s++) {
        identity(c->mounts[s]);
    }
    sp_cal_record r;
    if (sp_calstore_load(&r) == 1 && r.n_sensors == c->n_sensors) {
        use_record(c, &r); /* a record for another sensor count is another model's: not applied */
    }
}

void sp_calib_begin(sp_calib *c, uint16_t frames, uint16_t max_motion_q14, const int16_t (*ref)[4])
{
    c->collecting = true;
    c->raw_can = false;
    c->want = frames;
    c->got = 0;
    c->max_motion_q14 = max_motion_q14;
    c->window_motion_q14 = 0;
    memset(c->sum, 0, sizeof c->sum);
    for (uint8_t s = 0; s < c->n_sensors; s++) {
        if (ref != NULL) {
            memcpy(c->ref[s], ref[s], sizeof c->ref[s]);
        } else {
            identity(c->ref[s]);
        }
    }
}

/* sin(theta/2) in Q14 of the rotation from a to b: isqrt(|vec(a* (x) b)|^2). */
static uint16_t half_sine(const int16_t a[4], const int16_t b[4])
{
    int16_t d[4];
    sp_qmul_conj(a, b, d);
    uint32_t s2 = 0;
    for (int i = 1; i < 4; i++) {
        s2 += (uint32_t)((int32_t)d[i] * d[i]);
    }
    return (uint16_t)sp_isqrt32(s2);
}

/* round_half_away(sum * 2^14 / isqrt(sum . sum)) per component; zero -> identity. */
static void normalize_sum(const int32_t sum[4], int16_t out[4])
{
    uint64_t n2 = 0;
    for (int i = 0; i < 4; i++) {
        n2 += (uint64_t)((int64_t)sum[i] * sum[i]);
    }
    const int64_t r = (int64_t)sp_isqrt64(n2);
    if (r == 0) {
        identity(out);
        return;
    }
    for (int i = 0; i < 4; i++) {
        const int64_t a = (int64_t)sum[i] * ((int64_t)1 << SP_Q_FRAC_BITS);
        const int64_t mag = ((a < 0 ? -a : a) + r / 2) / r;
        out[i] = sp_sat16(a < 0 ? -mag : mag);
    }
}

static int finish(sp_calib *c, int16_t *detail)
{
    c->collecting = false;
    if (c->window_motion_q14 > c->max_motion_q14) {
        *detail = (int16_t)(c->window_motion_q14 > 32767u ? 32767u : c->window_motion_q14);
        return SP_CALIB_E_NOT_STILL;
    }
    sp_cal_record r;
    memset(&r, 0, sizeof r);
    r.calibrated = true;
    r.n_sensors = c->n_sensors;
    r.frames = c->got;
    r.motion_q14 = c->window_motion_q14;
    for (uint8_t s = 0; s < c->n_sensors; s++) {
        int16_t mean[4], rel[4];
        normalize_sum(c->sum[s], mean);
        sp_qmul_conj(c->ref[s], mean, rel);
        sp_normalize(rel, r.mounts[s]);
        sp_canonical(r.mounts[s]);
    }
    for (unsigned s = c->n_sensors; s < SP_PROTO_MAX_SENSORS; s++) {
        identity(r.mounts[s]);
    }
    if (sp_calstore_available()) {
        int rc = sp_calstore_save(&r);
        if (rc != 0) {
            *detail = (int16_t)rc;
            return SP_CALIB_E_STORE; /* the calibration in use (and the stored one) stay */
        }
        use_record(c, &r);
    } else {
        use_record(c, &r);
        c->persistent = false; /* a board without a store: calibrated until reset */
        c->seq = 0;
    }
    return SP_CALIB_DONE;
}

int sp_calib_add(sp_calib *c, const int16_t (*frame)[4], int16_t *detail)
{
    *detail = 0;
    if (!c->collecting) {
        return SP_CALIB_E_IDLE;
    }
    for (uint8_t s = 0; s < c->n_sensors; s++) {
        const int rc = sp_check_quaternion(frame[s]);
        if (rc != SP_OK) {
            c->collecting = false;
            *detail = (int16_t)(rc == SP_ERR_INPUT_NAN_LIKE ? s : rc);
            return rc == SP_ERR_INPUT_NAN_LIKE ? SP_CALIB_E_MISSING : SP_CALIB_E_INPUT;
        }
    }
    for (uint8_t s = 0; s < c->n_sensors; s++) {
        const int16_t *q = frame[s];
        if (c->got == 0u) {
            memcpy(c->first[s], q, sizeof c->first[s]);
        }
        const uint16_t m = half_sine(c->first[s], q);
        if (m > c->window_motion_q14) {
            c->window_motion_q14 = m;
        }
        int64_t dot = 0;
        for (int i = 0; i < 4; i++) {
            dot += (int32_t)c->first[s][i] * q[i];
        }
        for (int i = 0; i < 4; i++) {
            c->sum[s][i] += dot < 0 ? -(int32_t)q[i] : (int32_t)q[i];
        }
    }
    c->got++;
    return c->got < c->want ? SP_CALIB_MORE : finish(c, detail);
}

int sp_calib_clear(sp_calib *c, int16_t *detail)
{
    *detail = 0;
    c->collecting = false;
    sp_cal_record r;
    memset(&r, 0, sizeof r);
    r.n_sensors = c->n_sensors == 0u ? 1u : c->n_sensors;
    for (unsigned s = 0; s < SP_PROTO_MAX_SENSORS; s++) {
        identity(r.mounts[s]);
    }
    if (sp_calstore_available()) {
        int rc = sp_calstore_save(&r);
        if (rc != 0) {
            *detail = (int16_t)rc;
            return SP_CALIB_E_STORE;
        }
        use_record(c, &r);
    } else {
        use_record(c, &r);
        c->persistent = false;
        c->seq = 0;
    }
    return SP_CALIB_DONE;
}

int sp_calib_apply(const sp_calib *c, int16_t (*sensors)[4], uint8_t n)
{
    if (!c->calibrated) {
        return SP_OK;
    }
    for (uint8_t s = 0; s < n; s++) {
        const int rc = sp_check_quaternion(sensors[s]);
        if (rc != SP_OK) {
            return rc;
        }
    }
    for (uint8_t s = 0; s < n && s < c->n_sensors; s++) {
        const int16_t *m = c->mounts[s];
        const int16_t inv[4] = {m[0], sp_sat16(-(int32_t)m[1]), sp_sat16(-(int32_t)m[2]), sp_sat16(-(int32_t)m[3])};
        sp_qmul(sensors[s], inv, sensors[s]);
    }
    return SP_OK;
}
