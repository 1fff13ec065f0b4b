/* The two-copy calibration record in the CALIBRATION flash region (sp_calstore.h has the format). */
#include "sp_calstore.h"

#include <string.h>

#include "sp_crc16.h"
#include "sp_flash.h"

#define RECORD_MAX (SP_CALSTORE_HEADER + 8u * SP_PROTO_MAX_SENSORS + 2u)
#define BUF_MAX    (RECORD_MAX + 2u * SP_CALSTORE_MAX_UNIT)

static void put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}
static void put_u32(uint8_t *p, uint32_t v)
{
    put_u16(p, (uint16_t)v);
    put_u16(p + 2, (uint16_t)(v >> 16));
}
static uint16_t get_u16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static uint32_t get_u32(const uint8_t *p) { return (uint32_t)get_u16(p) | ((uint32_t)get_u16(p + 2) << 16); }

static uint32_t round_up(uint32_t n, uint32_t unit) { return (n + unit - 1u) / unit * unit; }

/* The region, checked to hold two pages that each fit the largest record and its commit unit. */
static int region(sp_flash_region_info *info)
{
    if (sp_port_flash_region(SP_FLASH_REGION_CALIBRATION, info) != SP_FLASH_OK) {
        return SP_CALSTORE_E_NOSTORE;
    }
    const uint32_t u = info->write_unit;
    if (u == 0u || u > SP_CALSTORE_MAX_UNIT || (u & (u - 1u)) != 0u || info->page_size == 0u ||
        info->size < 2u * info->page_size || round_up(RECORD_MAX, u) + u > info->page_size) {
        return SP_CALSTORE_E_NOSTORE;
    }
    return 0;
}

bool sp_calstore_available(void)
{
    sp_flash_region_info info;
    return region(&info) == 0;
}

static uint32_t record_size(uint8_t n) { return SP_CALSTORE_HEADER + 8u * n + 2u; }

/* Copy i decoded into *out: 1 valid, 0 not, < 0 a read error. */
static int read_copy(const sp_flash_region_info *info, unsigned i, sp_cal_record *out)
{
    uint8_t buf[BUF_MAX];
    const uint32_t base = info->offset + i * info->page_size;
    int rc = sp_port_flash_read(base, buf, SP_CALSTORE_HEADER);
    if (rc != SP_FLASH_OK) {
        return rc;
    }
    const uint8_t n = buf[5];
    if (get_u32(buf) != SP_CALSTORE_MAGIC || buf[4] != SP_CALSTORE_FORMAT || n == 0u || n > SP_PROTO_MAX_SENSORS) {
        return 0;
    }
    const uint32_t size = record_size(n);
    const uint32_t commit = round_up(size, info->write_unit);
    rc = sp_port_flash_read(base, buf, commit + info->write_unit);
    if (rc != SP_FLASH_OK) {
        return rc;
    }
    if (sp_crc16(buf, size - 2u) != get_u16(buf + size - 2u)) {
        return 0;
    }
    for (uint32_t k = 0; k < info->write_unit; k++) {
        if (buf[commit + k] != 0u) {
            return 0; /* the record was written but its commit was not (or was torn) */
        }
    }
    memset(out, 0, sizeof *out);
    out->calibrated = (buf[6] & 1u) != 0u;
    out->n_sensors = n;
    out->seq = get_u32(buf + 8);
    out->frames = get_u16(buf + 12);
    out->motion_q14 = get_u16(buf + 14);
    for (uint8_t s = 0; s < n; s++) {
        for (int c = 0; c < 4; c++) {
            out->mounts[s][c] = (int16_t)get_u16(buf + SP_CALSTORE_HEADER + 8u * s + 2u * (unsigned)c);
        }
    }
    return 1;
}

/* The newest valid copy: its index (0/1) or -1 for none; rec filled. < -1: a read error. */
static int newest(const sp_flash_region_info *info, sp_cal_record *rec)
{
    sp_cal_record r[2];
    int ok[2];
    for (unsigned i = 0; i < 2u; i++) {
        ok[i] = read_copy(info, i, &r[i]);
        if (ok[i] < 0) {
            return ok[i] < -1 ? ok[i] : -2;
        }
    }
    int best = -1;
    if (ok[0] && ok[1]) {
        best = (int32_t)(r[1].seq - r[0].seq) > 0 ? 1 : 0;
    } else if (ok[0] || ok[1]) {
        best = ok[0] ? 0 : 1;
    }
    if (best >= 0) {
        *rec = r[best];
    }
    return best;
}

int sp_calstore_load(sp_cal_record *out)
{
    sp_flash_region_info info;
    int rc = region(&info);
    if (rc != 0) {
        return rc;
    }
    int best = newest(&info, out);
    return best < -1 ? best : (best >= 0 ? 1 : 0);
}

int sp_calstore_save(sp_cal_record *rec)
{
    sp_flash_region_info info;
    int rc = region(&info);
    if (rc != 0) {
        return rc;
    }
    if (rec->n_sensors == 0u || rec->n_sensors > SP_PROTO_MAX_SENSORS) {
        return SP_FLASH_E_RANGE;
    }
    sp_cal_record cur;
    const int best = newest(&info, &cur);
    if (best < -1) {
        return best;
    }
    rec->seq = best >= 0 ? cur.seq + 1u : 1u;
    const unsigned target = best == 0 ? 1u : 0u;
    uint8_t buf[BUF_MAX];
    const uint32_t size = record_size(rec->n_sensors);
    const uint32_t commit = round_up(size, info.write_unit);
    memset(buf, 0xFF, sizeof buf);
    put_u32(buf, SP_CALSTORE_MAGIC);
    buf[4] = (uint8_t)SP_CALSTORE_FORMAT;
    buf[5] = rec->n_sensors;
    buf[6] = rec->calibrated ? 1u : 0u;
    buf[7] = 0u;
    put_u32(buf + 8, rec->seq);
    put_u16(buf + 12, rec->frames);
    put_u16(buf + 14, rec->motion_q14);
    for (uint8_t s = 0; s < rec->n_sensors; s++) {
        for (int c = 0; c < 4; c++) {
            put_u16(buf + SP_CALSTORE_HEADER + 8u * s + 2u * (unsigned)c, (uint16_t)rec->mounts[s][c]);
        }
    }
    put_u16(buf + size - 2u, sp_crc16(buf, size - 2u));
    const uint32_t base = info.offset + target * info.page_size;
    rc = sp_port_flash_erase(base);
    if (rc == SP_FLASH_OK) {
        rc = sp_port_flash_write(base, buf, commit);
    }
    if (rc == SP_FLASH_OK) {
        uint8_t zero[SP_CALSTORE_MAX_UNIT];
        memset(zero, 0, sizeof zero);
        rc = sp_port_flash_write(base + commit, zero, info.write_unit);
    }
    return rc;
}
