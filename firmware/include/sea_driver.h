/* The motor-driver node, pure: frames and times in, frames out. A port of bench/driver/core.py
 * (DriverCore): the DISABLED/ENABLED/FAULT state machine, sessions, E2E receivers, watchdogs, the
 * RES-CLF QP, ParamSet/ParamAck, heartbeat and telemetry, following the safety rules of
 * docs/architecture.md. No allocation, no I/O, no clock: the caller passes monotonic nanoseconds. */
#ifndef SEA_DRIVER_H
#define SEA_DRIVER_H

#include <stdint.h>

#include "sea_clf.h"
#include "sea_e2e.h"

typedef enum { SEA_DISABLED = 0, SEA_ENABLED = 1, SEA_FAULT = 2 } sea_state_t;

typedef struct {
    uint16_t id;
    uint8_t len;
    uint8_t data[8];
} sea_frame_t;

#define SEA_MAX_OUT 3 /* frames one call can produce */

typedef struct {
    sea_frame_t f[SEA_MAX_OUT];
    uint8_t n;
} sea_out_t;

typedef struct {
    uint8_t node_id;
    float eps_inv, tau_max, J, b, k, rate_cutoff_hz, setpoint_timeout_s, encoder_timeout_s;
    float q11, q12, q22;
    float pd_kp, pd_kd, dob_cutoff_hz; /* baseline loops (pd, pd_dob) */
    uint8_t controller_kind;           /* 0 res_clf_qp, 1 pd, 2 pd_dob (bench.control.CONTROLLER_KINDS) */
    uint8_t feedforward, e2e_max_delta;
    uint32_t counts_per_rev, telemetry_decimation, lockstep_period;
    double control_rate_hz;
    int64_t heartbeat_period_ns;
    uint16_t first_session;
} sea_config_t;

/* Event hook (optional, may be NULL): kind is a static string, a and b details. */
typedef void (*sea_event_fn)(void *ctx, int64_t now_ns, const char *kind, int32_t a, int32_t b);

typedef struct {
    sea_config_t cfg;
    sea_clf_t clf;
    sea_pd_t pd; /* controller_kind 1 or 2 */
    sea_rate_t rate;
    sea_e2e_rx_t rx_enc, rx_sp;
    sea_state_t state;
    uint8_t fault_code;
    uint16_t session, next_session;
    uint32_t ctl_seq;
    int32_t param_seq;
    uint64_t ticks;
    uint64_t valid_setpoints;
    uint64_t sp_tick, sp_interval;
    uint32_t telemetry_count;
    uint8_t hb_counter, cmd_counter, ack_counter, grant_counter;
    uint8_t has_sp, has_last_seq, has_last_sp, has_last_invalid, has_last_enc, has_last_hb, has_held;
    uint16_t last_seq;
    float sp_tau, sp_dot, sp_ddot;
    int64_t last_sp_ns, last_invalid_ns, last_enc_ns, last_hb_ns;
    int64_t sp_timeout_ns, enc_timeout_ns, period_ns;
    int32_t raw_limit; /* largest |TauM| raw that does not exceed tau_max */
    float dt_s;
    /* lockstep: the encoder frame waiting for its setpoint */
    uint32_t held_motor, held_joint;
    uint16_t held_seq;
    uint32_t held_step;
    /* counters */
    uint32_t late_cycles, decode_errors, bad_sequence, invalid_setpoints, control_rejected, param_rejected;
    uint32_t foreign_frames, commands;
    sea_event_fn on_event;
    void *event_ctx;
} sea_driver_t;

/* Bus parameters: ParamIds 1 .. SEA_N_PARAMS - 1 of the DBC value table. */
#define SEA_N_PARAMS 21
enum { SEA_PARAM_FLOAT = 0, SEA_PARAM_BOOL = 1, SEA_PARAM_INT = 2, SEA_PARAM_POW2 = 3 };
/* The accepted range (inclusive) and kind of parameter id: 0, or -1 for an unknown id. */
int sea_param_range(unsigned id, double *lo, double *hi, int *kind);

void sea_config_default(sea_config_t *cfg);
/* 0, or -1 if the configuration is not valid (e.g. Q not positive definite). */
int sea_driver_init(sea_driver_t *d, const sea_config_t *cfg);
/* One received frame (received_ns == SEA_TIME_UNKNOWN: receive time unknown); appends what to send to out. */
void sea_driver_on_frame(sea_driver_t *d, uint16_t id, const uint8_t *data, uint8_t len, int64_t now_ns,
                         int64_t received_ns, sea_out_t *out);
/* Watchdogs and the heartbeat; call every millisecond or so. */
void sea_driver_poll(sea_driver_t *d, int64_t now_ns, sea_out_t *out);
/* The process stops: leave ENABLED, say so in a heartbeat. */
void sea_driver_shutdown(sea_driver_t *d, int64_t now_ns, sea_out_t *out);
uint32_t sea_driver_rejected(const sea_driver_t *d);

#endif
