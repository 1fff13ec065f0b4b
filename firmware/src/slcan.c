/* SLCAN line parser and frame encoder. */
#include "sp_slcan.h"

#include <string.h>

static const char HEX[] = "0123456789ABCDEF";

void sp_slcan_init(sp_slcan *s)
{
    memset(s, 0, sizeof *s);
    s->bitrate = 6; /* 500 kbit/s */
}

void sp_slcan_discard_line(sp_slcan *s)
{
    s->len = 0;
    s->overlong = false;
}

static int hexval(char c)
{
    if (c >= '0' && c <= '9') {
        return c - '0';
    }
    if (c >= 'A' && c <= 'F') {
        return c - 'A' + 10;
    }
    if (c >= 'a' && c <= 'f') {
        return c - 'a' + 10;
    }
    return -1;
}

/* Parse n hex digits; -1 on a non-hex character. */
static long hexn(const char *p, size_t n)
{
    long v = 0;
    for (size_t i = 0; i < n; i++) {
        int h = hexval(p[i]);
        if (h < 0) {
            return -1;
        }
        v = (v << 4) | h;
    }
    return v;
}

static size_t put(char *reply, const char *text)
{
    size_t n = strlen(text);
    if (n > SP_SLCAN_REPLY_MAX) {
        n = SP_SLCAN_REPLY_MAX;
    }
    memcpy(reply, text, n);
    return n;
}

/* Parse "tIIILDD.." / "TIIIIIIIILDD.." / "rIIIL" / "RIIIIIIIIL" (is_ext, is_rtr). */
static bool parse_frame(const char *l, size_t n, bool ext, bool rtr, sp_can_frame *f)
{
    size_t id_digits = ext ? 8u : 3u;
    if (n < 1 + id_digits + 1) {
        return false;
    }
    long id = hexn(l + 1, id_digits);
    int dlc = hexval(l[1 + id_digits]);
    if (id < 0 || dlc < 0 || dlc > 8 || (!ext && id > 0x7FF) || (ext && id > 0x1FFFFFFFL)) {
        return false;
    }
    size_t want = 1 + id_digits + 1 + (rtr ? 0u : (size_t)dlc * 2u);
    if (n != want) {
        return false;
    }
    f->id = (uint16_t)(ext ? 0 : id);
    f->dlc = (uint8_t)dlc;
    memset(f->data, 0, sizeof f->data);
    if (!rtr) {
        for (int i = 0; i < dlc; i++) {
            long v = hexn(l + 1 + id_digits + 1 + 2 * (size_t)i, 2);
            if (v < 0) {
                return false;
            }
            f->data[i] = (uint8_t)v;
        }
    }
    return true;
}

static unsigned run_line(sp_slcan *s, sp_can_frame *frame, char *reply, size_t *rl)
{
    const char *l = s->line;
    size_t n = s->len;
    sp_can_frame tmp;
    if (n == 0) {
        return 0; /* empty line (e.g. CR LF): ignored */
    }
    switch (l[0]) {
    case 'O':
    case 'L':
        if (n != 1) {
            break;
        }
        s->open = true;
        *rl = put(reply, "\r");
        return SP_SLCAN_REPLY | SP_SLCAN_VALID;
    case 'C':
        if (n != 1) {
            break;
        }
        s->open = false;
        *rl = put(reply, "\r");
        return SP_SLCAN_REPLY | SP_SLCAN_VALID;
    case 'S':
        if (n != 2 || l[1] < '0' || l[1] > '8' || s->open) {
            break;
        }
        s->bitrate = (uint8_t)(l[1] - '0');
        *rl = put(reply, "\r");
        return SP_SLCAN_REPLY | SP_SLCAN_VALID;
    case 's':
        if (n != 5 || hexn(l + 1, 4) < 0 || s->open) {
            break;
        }
        *rl = put(reply, "\r");
        return SP_SLCAN_REPLY | SP_SLCAN_VALID;
    case 'V':
        if (n != 1) {
            break;
        }
        *rl = put(reply, "V0101\r");
        return SP_SLCAN_REPLY | SP_SLCAN_VALID;
    case 'v':
        if (n != 1) {
            break;
        }
        *rl = put(reply, "v0101\r");
        return SP_SLCAN_REPLY | SP_SLCAN_VALID;
    case 'N':
        if (n != 1) {
            break;
        }
        *rl = put(reply, "NSP01\r");
        return SP_SLCAN_REPLY | SP_SLCAN_VALID;
    case 'F':
        if (n != 1) {
            break;
        }
        *rl = put(reply, "F00\r");
        return SP_SLCAN_REPLY | SP_SLCAN_VALID;
    case 'Z':
        if (n != 2 || (l[1] != '0' && l[1] != '1')) {
            break;
        }
        *rl = put(reply, "\r");
        return SP_SLCAN_REPLY | SP_SLCAN_VALID;
    case 't':
    case 'T':
    case 'r':
    case 'R': {
        bool ext = (l[0] == 'T' || l[0] == 'R');
        bool rtr = (l[0] == 'r' || l[0] == 'R');
        if (!s->open || !parse_frame(l, n, ext, rtr, &tmp)) {
            break;
        }
        *rl = put(reply, ext ? "Z\r" : "z\r");
        if (!ext && !rtr) {
            *frame = tmp;
            return SP_SLCAN_FRAME | SP_SLCAN_REPLY | SP_SLCAN_VALID;
        }
        return SP_SLCAN_REPLY | SP_SLCAN_VALID;
    }
    default: break;
    }
    s->errors++;
    *rl = put(reply, "\a");
    return SP_SLCAN_REPLY | SP_SLCAN_ERROR;
}

unsigned sp_slcan_byte(sp_slcan *s, uint8_t b, sp_can_frame *frame, char reply[SP_SLCAN_REPLY_MAX], size_t *reply_len)
{
    *reply_len = 0;
    if (b == '\n') {
        return 0;
    }
    if (b == 0) {
        sp_slcan_discard_line(s); /* never part of SLCAN text: a COBS delimiter, drop the partial line */
        return 0;
    }
    if (b != '\r') {
        if (s->len < SP_SLCAN_LINE_MAX) {
            s->line[s->len++] = (char)b;
        } else {
            s->overlong = true;
        }
        return 0;
    }
    unsigned r;
    if (s->overlong) {
        s->errors++;
        *reply_len = put(reply, "\a");
        r = SP_SLCAN_REPLY | SP_SLCAN_ERROR;
    } else {
        r = run_line(s, frame, reply, reply_len);
    }
    s->len = 0;
    s->overlong = false;
    return r;
}

size_t sp_slcan_encode(const sp_can_frame *f, char *out, size_t cap)
{
    uint8_t dlc = f->dlc > 8 ? 8 : f->dlc;
    size_t need = 1u + 3u + 1u + 2u * dlc + 1u;
    if (cap < need) {
        return 0;
    }
    size_t i = 0;
    out[i++] = 't';
    out[i++] = HEX[(f->id >> 8) & 0x7u];
    out[i++] = HEX[(f->id >> 4) & 0xFu];
    out[i++] = HEX[f->id & 0xFu];
    out[i++] = (char)('0' + dlc);
    for (uint8_t k = 0; k < dlc; k++) {
        out[i++] = HEX[f->data[k] >> 4];
        out[i++] = HEX[f->data[k] & 0xFu];
    }
    out[i++] = '\r';
    return i;
}
