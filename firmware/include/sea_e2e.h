/* E2E protection in the style of AUTOSAR profile 2, as bench/protocol/e2e.py: CRC-8/AUTOSAR over
 * bytes 1..n-1 then a 4-byte context (data id, node id, session low byte, freshness bits 4..11),
 * the alive counter in the low nibble of byte 1. A refused frame never moves a receiver. */
#ifndef SEA_E2E_H
#define SEA_E2E_H

#include <stdint.h>

typedef enum {
    SEA_E2E_OK = 0,
    SEA_E2E_CRC_ERROR,
    SEA_E2E_REPEATED,
    SEA_E2E_WRONG_SEQUENCE,
    SEA_E2E_STALE,
    SEA_E2E_N_VERDICTS
} sea_e2e_verdict_t;

#define SEA_E2E_RESYNC_WINDOW 64
/* a receive time that is not known (no age check) */
#define SEA_TIME_UNKNOWN INT64_MIN

uint8_t sea_e2e_crc(const uint8_t *data, uint8_t len, uint8_t data_id, uint8_t node_id, uint8_t session,
                    uint32_t freshness);

typedef struct {
    uint8_t data_id, node_id, session_byte, extended, max_delta, length;
    uint8_t has_last, has_pending;
    int32_t last;    /* plain: counter; extended: frame count (-1 before the first) */
    int32_t pending; /* resynchronisation candidate */
    int64_t max_age_ns; /* < 0: no age check */
    uint32_t counts[SEA_E2E_N_VERDICTS];
    uint32_t lost;
} sea_e2e_rx_t;

void sea_e2e_rx_init(sea_e2e_rx_t *rx, uint8_t data_id, uint8_t node_id, uint16_t session, uint8_t extended,
                     uint8_t max_delta);
void sea_e2e_rx_reset(sea_e2e_rx_t *rx, int32_t session); /* session < 0: keep it */
/* received_ns == SEA_TIME_UNKNOWN: receive time unknown (no age check) */
sea_e2e_verdict_t sea_e2e_rx_check(sea_e2e_rx_t *rx, const uint8_t *data, uint8_t len, int64_t now_ns,
                                   int64_t received_ns);
uint32_t sea_e2e_rx_rejected(const sea_e2e_rx_t *rx);

#endif
