/* E2E receiver: a line-by-line port of bench/protocol/e2e.py (E2EReceiver). */
#include "sea_e2e.h"

#include <string.h>

static const uint8_t crc_table[256] = {
    0x00, 0x2F, 0x5E, 0x71, 0xBC, 0x93, 0xE2, 0xCD, 0x57, 0x78, 0x09, 0x26,
    0xEB, 0xC4, 0xB5, 0x9A, 0xAE, 0x81, 0xF0, 0xDF, 0x12, 0x3D, 0x4C, 0x63,
    0xF9, 0xD6, 0xA7, 0x88, 0x45, 0x6A, 0x1B, 0x34, 0x73, 0x5C, 0x2D, 0x02,
    0xCF, 0xE0, 0x91, 0xBE, 0x24, 0x0B, 0x7A, 0x55, 0x98, 0xB7, 0xC6, 0xE9,
    0xDD, 0xF2, 0x83, 0xAC, 0x61, 0x4E, 0x3F, 0x10, 0x8A, 0xA5, 0xD4, 0xFB,
    0x36, 0x19, 0x68, 0x47, 0xE6, 0xC9, 0xB8, 0x97, 0x5A, 0x75, 0x04, 0x2B,
    0xB1, 0x9E, 0xEF, 0xC0, 0x0D, 0x22, 0x53, 0x7C, 0x48, 0x67, 0x16, 0x39,
    0xF4, 0xDB, 0xAA, 0x85, 0x1F, 0x30, 0x41, 0x6E, 0xA3, 0x8C, 0xFD, 0xD2,
    0x95, 0xBA, 0xCB, 0xE4, 0x29, 0x06, 0x77, 0x58, 0xC2, 0xED, 0x9C, 0xB3,
    0x7E, 0x51, 0x20, 0x0F, 0x3B, 0x14, 0x65, 0x4A, 0x87, 0xA8, 0xD9, 0xF6,
    0x6C, 0x43, 0x32, 0x1D, 0xD0, 0xFF, 0x8E, 0xA1, 0xE3, 0xCC, 0xBD, 0x92,
    0x5F, 0x70, 0x01, 0x2E, 0xB4, 0x9B, 0xEA, 0xC5, 0x08, 0x27, 0x56, 0x79,
    0x4D, 0x62, 0x13, 0x3C, 0xF1, 0xDE, 0xAF, 0x80, 0x1A, 0x35, 0x44, 0x6B,
    0xA6, 0x89, 0xF8, 0xD7, 0x90, 0xBF, 0xCE, 0xE1, 0x2C, 0x03, 0x72, 0x5D,
    0xC7, 0xE8, 0x99, 0xB6, 0x7B, 0x54, 0x25, 0x0A, 0x3E, 0x11, 0x60, 0x4F,
    0x82, 0xAD, 0xDC, 0xF3, 0x69, 0x46, 0x37, 0x18, 0xD5, 0xFA, 0x8B, 0xA4,
    0x05, 0x2A, 0x5B, 0x74, 0xB9, 0x96, 0xE7, 0xC8, 0x52, 0x7D, 0x0C, 0x23,
    0xEE, 0xC1, 0xB0, 0x9F, 0xAB, 0x84, 0xF5, 0xDA, 0x17, 0x38, 0x49, 0x66,
    0xFC, 0xD3, 0xA2, 0x8D, 0x40, 0x6F, 0x1E, 0x31, 0x76, 0x59, 0x28, 0x07,
    0xCA, 0xE5, 0x94, 0xBB, 0x21, 0x0E, 0x7F, 0x50, 0x9D, 0xB2, 0xC3, 0xEC,
    0xD8, 0xF7, 0x86, 0xA9, 0x64, 0x4B, 0x3A, 0x15, 0x8F, 0xA0, 0xD1, 0xFE,
    0x33, 0x1C, 0x6D, 0x42
};

uint8_t sea_e2e_crc(const uint8_t *data, uint8_t len, uint8_t data_id, uint8_t node_id, uint8_t session,
                    uint32_t freshness)
{
    uint8_t c = 0xFF;
    uint8_t i;
    for (i = 1; i < len; i++)
        c = crc_table[c ^ data[i]];
    c = crc_table[c ^ data_id];
    c = crc_table[c ^ node_id];
    c = crc_table[c ^ session];
    c = crc_table[c ^ (uint8_t)((freshness >> 4) & 0xFFu)];
    return (uint8_t)(c ^ 0xFF);
}

void sea_e2e_rx_init(sea_e2e_rx_t *rx, uint8_t data_id, uint8_t node_id, uint16_t session, uint8_t extended,
                     uint8_t max_delta)
{
    memset(rx, 0, sizeof *rx);
    rx->data_id = data_id;
    rx->node_id = node_id;
    rx->session_byte = (uint8_t)(session & 0xFFu);
    rx->extended = extended;
    rx->max_delta = max_delta;
    rx->length = 8;
    rx->max_age_ns = -1;
    sea_e2e_rx_reset(rx, -1);
}

void sea_e2e_rx_reset(sea_e2e_rx_t *rx, int32_t session)
{
    if (session >= 0)
        rx->session_byte = (uint8_t)(session & 0xFF);
    rx->has_last = rx->extended ? 1 : 0;
    rx->last = -1;
    rx->has_pending = 0;
    rx->pending = 0;
}

uint32_t sea_e2e_rx_rejected(const sea_e2e_rx_t *rx)
{
    return rx->counts[SEA_E2E_CRC_ERROR] + rx->counts[SEA_E2E_REPEATED] + rx->counts[SEA_E2E_WRONG_SEQUENCE]
           + rx->counts[SEA_E2E_STALE];
}

static int crc_ok(const sea_e2e_rx_t *rx, const uint8_t *data, int32_t fv)
{
    return sea_e2e_crc(data, rx->length, rx->data_id, rx->node_id, rx->session_byte, (uint32_t)fv) == data[0];
}

static int stale(const sea_e2e_rx_t *rx, int64_t now_ns, int64_t received_ns)
{
    return received_ns != SEA_TIME_UNKNOWN && rx->max_age_ns >= 0 && now_ns - received_ns > rx->max_age_ns;
}

static sea_e2e_verdict_t classify_plain(sea_e2e_rx_t *rx, const uint8_t *data, int64_t now_ns, int64_t rec_ns)
{
    int32_t counter, delta;
    if (!crc_ok(rx, data, 0))
        return SEA_E2E_CRC_ERROR;
    counter = data[1] & 0x0F;
    if (!rx->has_last) {
        rx->last = counter;
        rx->has_last = 1;
        return stale(rx, now_ns, rec_ns) ? SEA_E2E_STALE : SEA_E2E_OK;
    }
    delta = (counter - rx->last) & 0x0F;
    if (delta == 0)
        return SEA_E2E_REPEATED;
    if (delta > rx->max_delta) {
        int32_t pd = (counter - rx->pending) & 0x0F;
        if (!rx->has_pending || !(pd >= 1 && pd <= rx->max_delta)) {
            rx->pending = counter;
            rx->has_pending = 1;
            return SEA_E2E_WRONG_SEQUENCE;
        }
        delta = 1; /* resynchronised on two consecutive frames */
    }
    /* a STALE frame is the genuine next one, only too old to use: it still becomes the reference */
    rx->last = counter;
    rx->has_pending = 0;
    rx->lost += (uint32_t)(delta - 1);
    return stale(rx, now_ns, rec_ns) ? SEA_E2E_STALE : SEA_E2E_OK;
}

static sea_e2e_verdict_t classify_extended(sea_e2e_rx_t *rx, const uint8_t *data, int64_t now_ns, int64_t rec_ns)
{
    const int32_t counter = data[1] & 0x0F;
    const int32_t last = rx->last;
    int32_t step = (counter - last) & 0x0F;
    int32_t fv, cand;
    if (step == 0)
        step = 16;
    fv = last + step;
    if (step <= rx->max_delta && crc_ok(rx, data, fv)) {
        rx->last = fv;
        rx->has_pending = 0;
        rx->lost += (uint32_t)(step - 1);
        return stale(rx, now_ns, rec_ns) ? SEA_E2E_STALE : SEA_E2E_OK;
    }
    if (step == 16 && last >= 0 && crc_ok(rx, data, last))
        return SEA_E2E_REPEATED;
    if (rx->has_pending) {
        int32_t pstep = (counter - rx->pending) & 0x0F;
        if (pstep == 0)
            pstep = 16;
        if (pstep <= rx->max_delta && crc_ok(rx, data, rx->pending + pstep)) {
            rx->lost += (uint32_t)(rx->pending + pstep - last - 2);
            rx->last = rx->pending + pstep;
            rx->has_pending = 0;
            return stale(rx, now_ns, rec_ns) ? SEA_E2E_STALE : SEA_E2E_OK;
        }
    }
    for (cand = fv; cand <= last + SEA_E2E_RESYNC_WINDOW; cand += 16) {
        if (cand > last + rx->max_delta && crc_ok(rx, data, cand)) {
            rx->pending = cand;
            rx->has_pending = 1;
            return SEA_E2E_WRONG_SEQUENCE;
        }
    }
    return SEA_E2E_CRC_ERROR;
}

sea_e2e_verdict_t sea_e2e_rx_check(sea_e2e_rx_t *rx, const uint8_t *data, uint8_t len, int64_t now_ns,
                                   int64_t received_ns)
{
    sea_e2e_verdict_t v;
    if (len != rx->length)
        v = SEA_E2E_CRC_ERROR;
    else if (rx->extended)
        v = classify_extended(rx, data, now_ns, received_ns);
    else
        v = classify_plain(rx, data, now_ns, received_ns);
    rx->counts[v]++;
    return v;
}
