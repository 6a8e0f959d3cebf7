/* The platform seam: the only functions the portable core needs from a board. A port (firmware/linux
 * for Linux; an MCU's CAN peripheral and timer otherwise) implements these four. */
#ifndef SEA_HAL_H
#define SEA_HAL_H

#include <stdint.h>

#include "sea_driver.h"

/* Send one classic CAN frame (standard 11-bit ID). 0 on success, < 0 on error (the loop carries on). */
int sea_hal_can_send(const sea_frame_t *frame);
/* Wait up to timeout_ns (0: do not wait) for the next frame from another node. 1: frame stored in
 * *frame with its receive time *received_ns on the sea_hal_now_ns clock; 0: none; < 0: fatal error. */
int sea_hal_can_recv(sea_frame_t *frame, int64_t *received_ns, int64_t timeout_ns);
/* A monotonic clock in nanoseconds (never steps). */
int64_t sea_hal_now_ns(void);
/* 16 random bits for the first session after boot (a TRNG, or noise from an ADC). */
uint16_t sea_hal_random_u16(void);

/* The driver loop over the HAL: frames to the core as they arrive, the watchdogs and the heartbeat
 * every poll_ns; returns when *stop becomes non-zero (after a last heartbeat) or on a HAL error (< 0). */
int sea_app_run(sea_driver_t *d, volatile int *stop, int64_t poll_ns, int spin);

#endif
