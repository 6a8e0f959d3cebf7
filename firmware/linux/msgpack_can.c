/* A minimal msgpack writer/reader for python-can's udp_multicast datagrams (no allocation). */
#include "msgpack_can.h"

#include <string.h>

typedef struct {
    uint8_t *p;
    size_t n, cap;
} wbuf_t;

static void put(wbuf_t *w, const void *src, size_t k)
{
    if (w->n + k <= w->cap)
        memcpy(w->p + w->n, src, k);
    w->n += k;
}

static void put_u8(wbuf_t *w, uint8_t b)
{
    put(w, &b, 1);
}

static void put_key(wbuf_t *w, const char *s)
{
    const size_t k = strlen(s); /* all keys < 32 bytes: fixstr */
    put_u8(w, (uint8_t)(0xA0u | k));
    put(w, s, k);
}

static void put_bool(wbuf_t *w, int v)
{
    put_u8(w, v ? 0xC3 : 0xC2);
}

static void put_uint(wbuf_t *w, uint32_t v)
{
    if (v < 128) {
        put_u8(w, (uint8_t)v);
    } else if (v < 256) {
        put_u8(w, 0xCC);
        put_u8(w, (uint8_t)v);
    } else if (v < 65536) {
        put_u8(w, 0xCD);
        put_u8(w, (uint8_t)(v >> 8));
        put_u8(w, (uint8_t)v);
    } else {
        put_u8(w, 0xCE);
        put_u8(w, (uint8_t)(v >> 24));
        put_u8(w, (uint8_t)(v >> 16));
        put_u8(w, (uint8_t)(v >> 8));
        put_u8(w, (uint8_t)v);
    }
}

static void put_double(wbuf_t *w, double d)
{
    uint64_t u;
    int i;
    memcpy(&u, &d, sizeof u);
    put_u8(w, 0xCB);
    for (i = 7; i >= 0; i--)
        put_u8(w, (uint8_t)(u >> (8 * i)));
}

size_t sea_msgpack_pack_can(uint8_t *buf, size_t cap, double timestamp, uint32_t id, const uint8_t *data,
                            uint8_t len)
{
    wbuf_t w;
    w.p = buf;
    w.n = 0;
    w.cap = cap;
    put_u8(&w, 0x8B); /* fixmap, 11 entries, in python-can's order */
    put_key(&w, "timestamp");
    put_double(&w, timestamp);
    put_key(&w, "arbitration_id");
    put_uint(&w, id);
    put_key(&w, "is_extended_id");
    put_bool(&w, 0);
    put_key(&w, "is_remote_frame");
    put_bool(&w, 0);
    put_key(&w, "is_error_frame");
    put_bool(&w, 0);
    put_key(&w, "channel");
    put_u8(&w, 0xC0);
    put_key(&w, "dlc");
    put_uint(&w, len);
    put_key(&w, "data");
    put_u8(&w, 0xC4);
    put_u8(&w, len);
    put(&w, data, len);
    put_key(&w, "is_fd");
    put_bool(&w, 0);
    put_key(&w, "bitrate_switch");
    put_bool(&w, 0);
    put_key(&w, "error_state_indicator");
    put_bool(&w, 0);
    return w.n <= cap ? w.n : 0;
}

/* ------------------------------------------------------------------ reader */
typedef struct {
    const uint8_t *p;
    size_t n, i;
} rbuf_t;

enum { T_ERR, T_NIL, T_BOOL, T_INT, T_FLOAT, T_STR, T_BIN, T_OTHER };

typedef struct {
    int type;
    int64_t i;
    const uint8_t *s;
    uint32_t len;
} value_t;

static int need(const rbuf_t *r, size_t k)
{
    return r->n - r->i >= k;
}

static uint64_t be(const rbuf_t *r, size_t k)
{
    uint64_t v = 0;
    size_t j;
    for (j = 0; j < k; j++)
        v = (v << 8) | r->p[r->i + j];
    return v;
}

static int read_value(rbuf_t *r, value_t *v, int depth);

static int skip_n(rbuf_t *r, uint64_t count, int depth)
{
    value_t tmp;
    uint64_t j;
    for (j = 0; j < count; j++)
        if (read_value(r, &tmp, depth + 1) != 0)
            return -1;
    return 0;
}

static int raw(rbuf_t *r, value_t *v, int type, size_t hdr)
{
    uint64_t len;
    if (!need(r, hdr))
        return -1;
    len = be(r, hdr);
    r->i += hdr;
    if (!need(r, (size_t)len))
        return -1;
    v->type = type;
    v->s = r->p + r->i;
    v->len = (uint32_t)len;
    r->i += (size_t)len;
    return 0;
}

static int read_value(rbuf_t *r, value_t *v, int depth)
{
    uint8_t b;
    if (depth > 8 || !need(r, 1))
        return -1;
    b = r->p[r->i++];
    v->type = T_OTHER;
    if (b <= 0x7F) {
        v->type = T_INT;
        v->i = b;
    } else if (b >= 0xE0) {
        v->type = T_INT;
        v->i = (int8_t)b;
    } else if ((b & 0xE0) == 0xA0) {
        r->i--;
        if (!need(r, 1u + (b & 0x1Fu)))
            return -1;
        r->i++;
        v->type = T_STR;
        v->s = r->p + r->i;
        v->len = b & 0x1Fu;
        r->i += v->len;
    } else if ((b & 0xF0) == 0x80) {
        return skip_n(r, 2u * (b & 0x0Fu), depth);
    } else if ((b & 0xF0) == 0x90) {
        return skip_n(r, b & 0x0Fu, depth);
    } else {
        switch (b) {
        case 0xC0: v->type = T_NIL; break;
        case 0xC2: v->type = T_BOOL; v->i = 0; break;
        case 0xC3: v->type = T_BOOL; v->i = 1; break;
        case 0xC4: return raw(r, v, T_BIN, 1);
        case 0xC5: return raw(r, v, T_BIN, 2);
        case 0xC6: return raw(r, v, T_BIN, 4);
        case 0xD9: return raw(r, v, T_STR, 1);
        case 0xDA: return raw(r, v, T_STR, 2);
        case 0xDB: return raw(r, v, T_STR, 4);
        case 0xCA: if (!need(r, 4)) return -1; r->i += 4; v->type = T_FLOAT; break;
        case 0xCB: if (!need(r, 8)) return -1; r->i += 8; v->type = T_FLOAT; break;
        case 0xCC: case 0xCD: case 0xCE: case 0xCF: {
            size_t k = (size_t)1 << (b - 0xCC);
            if (!need(r, k)) return -1;
            v->i = (int64_t)be(r, k);
            if (b == 0xCF && v->i < 0) return -1;
            r->i += k;
            v->type = T_INT;
            break;
        }
        case 0xD0: case 0xD1: case 0xD2: case 0xD3: {
            size_t k = (size_t)1 << (b - 0xD0);
            uint64_t u;
            if (!need(r, k)) return -1;
            u = be(r, k);
            r->i += k;
            if (k == 1) v->i = (int8_t)u;
            else if (k == 2) v->i = (int16_t)u;
            else if (k == 4) v->i = (int32_t)u;
            else v->i = (int64_t)u;
            v->type = T_INT;
            break;
        }
        case 0xDC: if (!need(r, 2)) return -1; { uint64_t c = be(r, 2); r->i += 2; return skip_n(r, c, depth); }
        case 0xDD: if (!need(r, 4)) return -1; { uint64_t c = be(r, 4); r->i += 4; return skip_n(r, c, depth); }
        case 0xDE: if (!need(r, 2)) return -1; { uint64_t c = be(r, 2); r->i += 2; return skip_n(r, 2 * c, depth); }
        case 0xDF: if (!need(r, 4)) return -1; { uint64_t c = be(r, 4); r->i += 4; return skip_n(r, 2 * c, depth); }
        default: return -1; /* ext types and the reserved byte */
        }
    }
    return 0;
}

static int key_is(const value_t *k, const char *s)
{
    return k->type == T_STR && k->len == strlen(s) && memcmp(k->s, s, k->len) == 0;
}

int sea_msgpack_unpack_can(const uint8_t *buf, size_t n, uint32_t *id, const uint8_t **data, uint32_t *len,
                           int *flags)
{
    rbuf_t r;
    uint64_t count, j;
    int have_id = 0, have_data = 0;
    uint8_t b;
    r.p = buf;
    r.n = n;
    r.i = 0;
    if (!need(&r, 1))
        return -1;
    b = buf[r.i++];
    if ((b & 0xF0) == 0x80) {
        count = b & 0x0Fu;
    } else if (b == 0xDE && need(&r, 2)) {
        count = be(&r, 2);
        r.i += 2;
    } else if (b == 0xDF && need(&r, 4)) {
        count = be(&r, 4);
        r.i += 4;
    } else {
        return -1;
    }
    *flags = 0;
    for (j = 0; j < count; j++) {
        value_t k, v;
        if (read_value(&r, &k, 1) != 0 || read_value(&r, &v, 1) != 0)
            return -1;
        if (key_is(&k, "arbitration_id")) {
            if (v.type != T_INT || v.i < 0 || v.i > 0x1FFFFFFF)
                return -1;
            *id = (uint32_t)v.i;
            have_id = 1;
        } else if (key_is(&k, "data")) {
            if (v.type != T_BIN)
                return -1;
            *data = v.s;
            *len = v.len;
            have_data = 1;
        } else if (key_is(&k, "is_extended_id") || key_is(&k, "is_remote_frame") || key_is(&k, "is_error_frame")
                   || key_is(&k, "is_fd")) {
            /* python truthiness of the value */
            if ((v.type == T_BOOL || v.type == T_INT) && v.i != 0)
                *flags = 1;
            else if (v.type == T_FLOAT || ((v.type == T_STR || v.type == T_BIN) && v.len) || v.type == T_OTHER)
                *flags = 1;
        }
    }
    return have_id && have_data ? 0 : -1;
}
