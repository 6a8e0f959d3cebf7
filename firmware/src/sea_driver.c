/* The motor-driver node: a port of bench/driver/core.py (see include/sea_driver.h). Every rule of
 * docs/architecture.md "Safety rules" that concerns the driver is marked with its number. */
#include "sea_driver.h"

#include <math.h>
#include <string.h>

#include "sea_bench.h"
#include "sea_protocol.h"

#define FRESH_SLACK_NS 100 /* timeouts travel as float32: 0.0002 s arrives as 1.99999995e-4 s */
#define MAX_TIMEOUT_S 2.0
#define MAX_E2E_DELTA 3
#define NO_TIME INT64_MIN

enum { K_FLOAT = SEA_PARAM_FLOAT, K_BOOL = SEA_PARAM_BOOL, K_INT = SEA_PARAM_INT, K_POW2 = SEA_PARAM_POW2 };

typedef struct {
    double lo, hi;
    int kind;
} param_range_t;

/* ParamSet id -> range (inclusive), as the one table bench/driver/params.py PARAMS (tests/test_firmware.py
 * checks they are equal, through sea_param_range); index = ParamId of the DBC value table. */
static const param_range_t PARAMS[SEA_N_PARAMS] = {
    {0, 0, -1},                      /* 0: unknown */
    {1.0, 1e5, K_FLOAT},             /* EPS_INV */
    {1e-3, 32.0, K_FLOAT},           /* TAU_MAX */
    {1e-6, 10.0, K_FLOAT},           /* MODEL_J */
    {1e-6, 1e3, K_FLOAT},            /* MODEL_B */
    {1e-3, 1e6, K_FLOAT},            /* MODEL_K */
    {1e-4, MAX_TIMEOUT_S, K_FLOAT},  /* SETPOINT_TIMEOUT (rule 9) */
    {1e-4, MAX_TIMEOUT_S, K_FLOAT},  /* ENCODER_TIMEOUT (rule 9) */
    {0, 1, K_BOOL},                  /* FEEDFORWARD */
    {1.0, 3.4e38, K_FLOAT},          /* RATE_CUTOFF (about 3e38: no low-pass) */
    {1024.0, 262144.0, K_POW2},      /* COUNTS_PER_REV (rule 9) */
    {1, MAX_E2E_DELTA, K_INT},       /* E2E_MAX_DELTA (rule 9) */
    {1, 100000, K_INT},              /* TELEMETRY_DECIMATION */
    {1e-6, 1e6, K_FLOAT},            /* Q11 */
    {-1e6, 1e6, K_FLOAT},            /* Q12 */
    {1e-6, 1e6, K_FLOAT},            /* Q22 */
    {0, 100000, K_INT},              /* LOCKSTEP_PERIOD */
    {0, 1e12, K_FLOAT},              /* PD_KP */
    {0, 1e9, K_FLOAT},               /* PD_KD */
    {0.1, 1e4, K_FLOAT},             /* DOB_CUTOFF */
    {0, 2, K_INT},                   /* CONTROLLER_KIND: 0 res_clf_qp, 1 pd, 2 pd_dob */
};

int sea_param_range(unsigned id, double *lo, double *hi, int *kind)
{
    if (id < 1 || id >= SEA_N_PARAMS)
        return -1;
    *lo = PARAMS[id].lo;
    *hi = PARAMS[id].hi;
    *kind = PARAMS[id].kind;
    return 0;
}

void sea_config_default(sea_config_t *c)
{
    memset(c, 0, sizeof *c);
    c->node_id = 1;
    c->eps_inv = 900.0f;
    c->tau_max = 30.0f;
    c->J = 0.025f;
    c->b = 1.0f;
    c->k = 300.0f;
    c->feedforward = 0;
    c->rate_cutoff_hz = 1000.0f;
    c->counts_per_rev = 1u << 18;
    c->setpoint_timeout_s = 0.005f;
    c->encoder_timeout_s = 0.0006f;
    c->e2e_max_delta = 2;
    c->telemetry_decimation = 5;
    c->control_rate_hz = 5000.0;
    c->heartbeat_period_ns = 20000000;
    c->q11 = 1.0f;
    c->q12 = 0.0f;
    c->q22 = 1.0f;
    c->lockstep_period = 0;
    /* the tuning rule of bench/control/baseline.py on the nominal model: zeta 1, omega_n 340 rad/s,
     * Q-filter at omega_n (PD_OMEGA_N_RAD_S, PD_ZETA, DOB_CUTOFF_PER_OMEGA_N) */
    c->pd_kp = (float)(340.0 * 340.0 * 0.025 / 300.0 - 1.0);
    c->pd_kd = (float)((2.0 * 1.0 * 340.0 * 0.025 - 1.0) / 300.0);
    c->dob_cutoff_hz = (float)(1.0 * 340.0 / (2.0 * 3.14159265358979323846));
    c->controller_kind = 0;
    c->first_session = 0x5EA1;
}

static uint16_t valid_session(uint32_t s)
{
    s &= 0xFFFFu;
    return (uint16_t)((s & 0xFFu) ? s : ((s + 1u) & 0xFFFFu));
}

static void event(sea_driver_t *d, int64_t now, const char *kind, int32_t a, int32_t b)
{
    if (d->on_event)
        d->on_event(d->event_ctx, now, kind, a, b);
}

static int rebuild(sea_driver_t *d)
{
    const sea_config_t *c = &d->cfg;
    if (c->controller_kind == 0) {
        if (sea_clf_init(&d->clf, c->J, c->b, c->k, 1.0 / (double)c->eps_inv, c->tau_max, c->q11, c->q12, c->q22))
            return -1;
    } else if (c->controller_kind <= 2) {
        if (sea_pd_init(&d->pd, c->J, c->b, c->k, c->pd_kp, c->pd_kd, c->tau_max, c->controller_kind == 2,
                        c->dob_cutoff_hz, 1.0 / c->control_rate_hz))
            return -1;
    } else {
        return -1;
    }
    d->raw_limit = (int32_t)floor((double)c->tau_max / 0.001 + 1e-9);
    if (d->raw_limit > 32767)
        d->raw_limit = 32767;
    sea_rate_init(&d->rate, 1.0 / c->control_rate_hz, c->rate_cutoff_hz >= 3.4028234e38f ? INFINITY : c->rate_cutoff_hz);
    d->dt_s = (float)(1.0 / c->control_rate_hz);
    d->period_ns = (int64_t)(1e9 / c->control_rate_hz);
    d->sp_timeout_ns = (int64_t)((double)c->setpoint_timeout_s * 1e9);
    d->enc_timeout_ns = (int64_t)((double)c->encoder_timeout_s * 1e9);
    d->rx_enc.max_delta = d->rx_sp.max_delta = c->e2e_max_delta;
    d->rx_enc.max_age_ns = d->enc_timeout_ns; /* a frame older than its stream's timeout is stale */
    d->rx_sp.max_age_ns = d->sp_timeout_ns;
    return 0;
}

int sea_driver_init(sea_driver_t *d, const sea_config_t *cfg)
{
    memset(d, 0, sizeof *d);
    d->cfg = *cfg;
    if (cfg->node_id < 1 || cfg->node_id > 13 || !(cfg->control_rate_hz > 0.0))
        return -1;
    d->state = SEA_DISABLED;
    d->fault_code = SEA_BENCH_HEARTBEAT_FAULT_CODE_NONE_CHOICE;
    d->next_session = valid_session(cfg->first_session);
    d->param_seq = -1;
    sea_e2e_rx_init(&d->rx_enc, SEA_ENCODER_FEEDBACK_E2E_DATA_ID, cfg->node_id, 0, 0, cfg->e2e_max_delta);
    sea_e2e_rx_init(&d->rx_sp, SEA_TORQUE_SETPOINT_E2E_DATA_ID, cfg->node_id, 0, 1, cfg->e2e_max_delta);
    d->last_sp_ns = d->last_invalid_ns = d->last_enc_ns = d->last_hb_ns = NO_TIME;
    return rebuild(d);
}

uint32_t sea_driver_rejected(const sea_driver_t *d)
{
    return sea_e2e_rx_rejected(&d->rx_enc) + sea_e2e_rx_rejected(&d->rx_sp) + d->bad_sequence + d->decode_errors
           + d->invalid_setpoints + d->control_rejected + d->param_rejected;
}

/* ------------------------------------------------------------------ frame builders */
static uint16_t frame_id(const sea_driver_t *d, uint32_t cls)
{
    return (uint16_t)((cls << 4) | d->cfg.node_id);
}

static sea_frame_t *push(sea_out_t *out, uint16_t id)
{
    sea_frame_t *f;
    if (out->n >= SEA_MAX_OUT)
        return NULL;
    f = &out->f[out->n++];
    memset(f, 0, sizeof *f);
    f->id = id;
    f->len = 8;
    return f;
}

static void seal(const sea_driver_t *d, sea_frame_t *f, uint8_t data_id, uint16_t session)
{
    f->data[0] = sea_e2e_crc(f->data, 8, data_id, d->cfg.node_id, (uint8_t)(session & 0xFFu), 0);
}

static uint16_t sat16(uint32_t v)
{
    return (uint16_t)(v > 0xFFFFu ? 0xFFFFu : v);
}

static void heartbeat(sea_driver_t *d, int64_t now, sea_out_t *out)
{
    struct sea_bench_heartbeat_t m;
    sea_frame_t *f = push(out, frame_id(d, SEA_HEARTBEAT_CLASS));
    d->last_hb_ns = now;
    d->has_last_hb = 1;
    if (!f)
        return;
    memset(&m, 0, sizeof m);
    m.alive_counter = d->hb_counter;
    d->hb_counter = (uint8_t)((d->hb_counter + 1u) & 0x0Fu);
    m.state = (uint8_t)d->state;
    m.fault_code = d->fault_code;
    m.protocol_version = SEA_PROTOCOL_VERSION;
    m.rejected_frames = sat16(sea_driver_rejected(d));
    m.late_cycles = sat16(d->late_cycles);
    sea_bench_heartbeat_pack(f->data, &m, 8);
    seal(d, f, SEA_HEARTBEAT_E2E_DATA_ID, 0);
}

static int16_t raw_milli(float v, int32_t lim)
{
    float r = rintf(v * 1000.0f);
    if (!(r == r))
        r = 0.0f;
    if (r > (float)lim)
        r = (float)lim;
    if (r < (float)-lim)
        r = (float)-lim;
    return (int16_t)r;
}

/* ------------------------------------------------------------------ state machine */
static void fault(sea_driver_t *d, int64_t now, uint8_t code)
{
    if (d->state != SEA_FAULT)
        event(d, now, "fault", code, (int32_t)d->state);
    d->state = SEA_FAULT;
    d->fault_code = code;
    d->has_sp = 0;
}

static int fresh(int64_t now, int64_t t, int64_t timeout)
{
    return t != NO_TIME && now - t <= timeout + FRESH_SLACK_NS;
}

static int setpoint_fresh(const sea_driver_t *d, int64_t now)
{
    return d->has_last_sp && fresh(now, d->last_sp_ns, d->sp_timeout_ns);
}

static int encoder_fresh(const sea_driver_t *d, int64_t now)
{
    return d->has_last_enc && fresh(now, d->last_enc_ns, d->enc_timeout_ns);
}

static void check_watchdogs(sea_driver_t *d, int64_t now)
{
    if (d->state != SEA_ENABLED)
        return;
    if (!setpoint_fresh(d, now)) {
        const int invalid_newer = d->has_last_invalid && (!d->has_last_sp || d->last_invalid_ns > d->last_sp_ns);
        fault(d, now, invalid_newer ? SEA_BENCH_HEARTBEAT_FAULT_CODE_SETPOINT_INVALID_CHOICE
                                    : SEA_BENCH_HEARTBEAT_FAULT_CODE_SETPOINT_TIMEOUT_CHOICE);
    } else if (!encoder_fresh(d, now)) {
        fault(d, now, SEA_BENCH_HEARTBEAT_FAULT_CODE_ENCODER_TIMEOUT_CHOICE);
    }
}

static void control(sea_driver_t *d, uint32_t motor, uint32_t joint, uint16_t seq, uint32_t step, sea_out_t *out)
{
    const sea_config_t *c = &d->cfg;
    struct sea_bench_motor_command_t m;
    sea_clf_result_t res;
    sea_frame_t *f;
    const float theta = sea_theta_delta(motor, joint, c->counts_per_rev);
    const float rate = sea_rate_update(&d->rate, theta, step);
    float tau_d = 0.0f, tau_d_dot = 0.0f, tau_d_ddot = 0.0f, tau_m;
    const int enabled = d->state == SEA_ENABLED;
    uint8_t active, saturated;
    if (d->has_sp) {
        tau_d = d->sp_tau;
        tau_d_dot = d->sp_dot;
        tau_d_ddot = d->sp_ddot;
    }
    if (!c->feedforward) {
        tau_d_dot = tau_d_ddot = 0.0f;
    } else {
        /* between setpoints tau_d follows its Taylor expansion from the setpoint's tick (at most one
         * setpoint period): tau_d + tau_d_dot s + tau_d_ddot s^2 / 2 */
        const uint64_t cap = c->lockstep_period ? c->lockstep_period : d->sp_interval;
        uint64_t n = d->ticks - 1u - d->sp_tick;
        float s_x;
        if (d->ticks - 1u < d->sp_tick)
            n = 0; /* cannot happen: a setpoint's tick is never ahead of the encoder count */
        if (n > cap)
            n = cap;
        s_x = (float)n * d->dt_s;
        tau_d = tau_d + s_x * (tau_d_dot + 0.5f * s_x * tau_d_ddot);
        tau_d_dot = tau_d_dot + s_x * tau_d_ddot;
    }
    if (c->controller_kind == 0)
        sea_clf_solve(&d->clf, theta, rate, tau_d, tau_d_dot, tau_d_ddot, &res);
    else
        sea_pd_solve(&d->pd, theta, rate, tau_d, tau_d_dot, tau_d_ddot, &res);
    if (!d->has_sp) { /* no setpoint of this session since enabling: hold zero torque (rule 7) */
        tau_m = 0.0f;
        active = saturated = 0;
    } else {
#ifdef SEA_MUTANT_TORQUE_WHEN_DISABLED /* deliberately broken build: torque outside ENABLED */
        tau_m = res.tau_m;
#else
        tau_m = enabled ? res.tau_m : 0.0f;
#endif
        active = (uint8_t)(enabled && res.active);
        saturated = (uint8_t)(enabled && res.saturated);
    }
    if (c->controller_kind != 0) { /* the observer's input: the command sent, within the frame's limit */
        const float lim = (float)d->raw_limit * 0.001f;
        sea_pd_applied(&d->pd, tau_m > lim ? lim : (tau_m < -lim ? -lim : tau_m));
    }
    f = push(out, frame_id(d, SEA_MOTOR_COMMAND_CLASS));
    if (f) {
        memset(&m, 0, sizeof m);
        m.alive_counter = d->cmd_counter;
        d->cmd_counter = (uint8_t)((d->cmd_counter + 1u) & 0x0Fu);
        m.active = active;
        m.saturated = saturated;
        m.enabled = (uint8_t)enabled;
        m.tau_m = raw_milli(tau_m, d->raw_limit);
        m.echo_seq = seq;
        sea_bench_motor_command_pack(f->data, &m, 8);
        seal(d, f, SEA_MOTOR_COMMAND_E2E_DATA_ID, 0);
        d->commands++;
    }
    if (++d->telemetry_count >= c->telemetry_decimation) {
        struct sea_bench_driver_telemetry_t t;
        float v = res.V;
        float tau_s = c->k * theta;
        d->telemetry_count = 0;
        if (tau_s > 32.767f)
            tau_s = 32.767f;
        if (tau_s < -32.768f)
            tau_s = -32.768f;
        if (!(v < 3.4028234e38f))
            v = 3.4028234e38f;
        f = push(out, frame_id(d, SEA_DRIVER_TELEMETRY_CLASS));
        if (f) {
            memset(&t, 0, sizeof t);
            t.tau_s = raw_milli(tau_s, 32768);
            t.tau_m = raw_milli(tau_m, d->raw_limit);
            t.v = v;
            sea_bench_driver_telemetry_pack(f->data, &t, 8);
        }
    }
}

static void on_encoder(sea_driver_t *d, const uint8_t *data, uint8_t len, int64_t now, int64_t rec, sea_out_t *out)
{
    struct sea_bench_encoder_feedback_t m;
    uint32_t step = 1;
    const uint32_t lp = d->cfg.lockstep_period;
    if (sea_e2e_rx_check(&d->rx_enc, data, len, now, rec) != SEA_E2E_OK) {
        check_watchdogs(d, now);
        return;
    }
    if (sea_bench_encoder_feedback_unpack(&m, data, len) != 0) {
        d->decode_errors++;
        return;
    }
    if (d->has_last_seq) {
        step = (uint32_t)(uint16_t)(m.seq - d->last_seq);
        if (step == 0 || step >= 0x8000u) {
            d->bad_sequence++;
            check_watchdogs(d, now);
            return;
        }
    }
    d->last_seq = m.seq;
    d->has_last_seq = 1;
    d->ticks += step;
    if (rec != SEA_TIME_UNKNOWN && now - rec > d->period_ns)
        d->late_cycles++;
    check_watchdogs(d, now); /* a gap longer than the encoder timeout faults before this frame is used */
    d->last_enc_ns = now;
    d->has_last_enc = 1;
    if (lp && d->valid_setpoints <= (d->ticks - 1u) / lp) {
        /* lockstep: this tick's setpoint has not arrived yet: answer when it does */
        d->has_held = 1;
        d->held_motor = m.motor_counts;
        d->held_joint = m.joint_counts;
        d->held_seq = m.seq;
        d->held_step = step;
        return;
    }
    control(d, m.motor_counts, m.joint_counts, m.seq, step, out);
}

static void on_setpoint(sea_driver_t *d, const uint8_t *data, uint8_t len, int64_t now, int64_t rec, sea_out_t *out)
{
    struct sea_bench_torque_setpoint_t m;
    uint64_t tick, lp;
    int release;
    if (d->session == 0) { /* no session: nothing to check a setpoint against */
        d->control_rejected++;
        return;
    }
    if (sea_e2e_rx_check(&d->rx_sp, data, len, now, rec) != SEA_E2E_OK)
        return; /* rules 2, 3, 4: the receiver refuses corrupt, replayed, foreign and stale frames */
    sea_bench_torque_setpoint_unpack(&m, data, len);
    if (fabs((double)m.tau_d * 0.001) > (double)d->cfg.tau_max) {
        /* intact but asks for more than the motor can hold: counted, never used, feeds no watchdog */
        d->invalid_setpoints++;
        d->last_invalid_ns = now;
        d->has_last_invalid = 1;
        return;
    }
    d->sp_tau = (float)((double)m.tau_d * 0.001);
    d->sp_dot = (float)((double)m.tau_d_dot * 0.01);
    d->sp_ddot = (float)m.tau_d_ddot;
    d->has_sp = 1;
    d->last_sp_ns = now;
    d->has_last_sp = 1;
    d->valid_setpoints++;
    lp = d->cfg.lockstep_period ? d->cfg.lockstep_period : 1u;
    release = d->has_held && d->valid_setpoints > (d->ticks - 1u) / lp;
    tick = release ? d->ticks - 1u : d->ticks; /* the first tick that uses this setpoint */
    d->sp_interval = d->valid_setpoints > 1u && tick > d->sp_tick ? tick - d->sp_tick : 0u;
    d->sp_tick = tick;
    if (release) {
        d->has_held = 0;
        control(d, d->held_motor, d->held_joint, d->held_seq, d->held_step, out);
    }
}

static void open_session(sea_driver_t *d, uint16_t tag, int64_t now, sea_out_t *out)
{
    struct sea_bench_session_grant_t m;
    sea_frame_t *f;
    uint16_t s;
    if (d->state == SEA_ENABLED) { /* rule 3: only while not ENABLED */
        d->control_rejected++;
        event(d, now, "session_refused", (int32_t)d->state, 0);
        heartbeat(d, now, out);
        return;
    }
    s = d->session = d->next_session;
    d->next_session = valid_session((uint32_t)s + 1u);
    d->ctl_seq = 0;
    d->param_seq = -1;
    sea_e2e_rx_reset(&d->rx_sp, s);
    sea_e2e_rx_reset(&d->rx_enc, -1); /* the plant may have restarted meanwhile */
    d->has_last_seq = 0;
    d->ticks = d->valid_setpoints = d->sp_tick = d->sp_interval = 0;
    d->has_held = 0;
    d->has_sp = 0;
    d->has_last_sp = d->has_last_invalid = 0;
    d->last_sp_ns = d->last_invalid_ns = NO_TIME;
    event(d, now, "session_opened", s, tag);
    f = push(out, frame_id(d, SEA_SESSION_GRANT_CLASS));
    if (f) {
        memset(&m, 0, sizeof m);
        m.alive_counter = d->grant_counter;
        d->grant_counter = (uint8_t)((d->grant_counter + 1u) & 0x0Fu);
        m.session = s;
        m.request_tag = tag;
        sea_bench_session_grant_pack(f->data, &m, 8);
        seal(d, f, SEA_SESSION_GRANT_E2E_DATA_ID, 0);
    }
    heartbeat(d, now, out);
}

static void on_control(sea_driver_t *d, const uint8_t *data, uint8_t len, int64_t now, sea_out_t *out)
{
    struct sea_bench_driver_control_t m;
    int opening;
    if (len != 8) {
        d->control_rejected++;
        return;
    }
    sea_bench_driver_control_unpack(&m, data, len);
    if (m.command > SEA_BENCH_DRIVER_CONTROL_COMMAND_OPEN_SESSION_CHOICE) { /* outside the value table */
        d->decode_errors++;
        return;
    }
    opening = m.command == SEA_BENCH_DRIVER_CONTROL_COMMAND_OPEN_SESSION_CHOICE;
    if (sea_e2e_crc(data, 8, SEA_DRIVER_CONTROL_E2E_DATA_ID, d->cfg.node_id,
                    (uint8_t)(opening ? 0u : (m.session & 0xFFu)), 0) != data[0]
        || m.target_node != d->cfg.node_id) { /* rule 4 */
        d->control_rejected++;
        return;
    }
    if (opening) {
        open_session(d, m.session, now, out);
        return;
    }
    if (m.command == SEA_BENCH_DRIVER_CONTROL_COMMAND_ESTOP_CHOICE
        || m.command == SEA_BENCH_DRIVER_CONTROL_COMMAND_DISABLE_CHOICE) {
        /* rule 1: less energy is honoured whenever genuine for this node, this session or none */
        if ((m.session != 0 && m.session != d->session)
#ifdef SEA_MUTANT_STOP_NEEDS_SEQ /* deliberately broken build: a stop must be in sequence */
            || m.seq <= d->ctl_seq
#endif
        ) {
            d->control_rejected++;
            return;
        }
        if (m.session && m.seq > d->ctl_seq)
            d->ctl_seq = m.seq;
        if (m.command == SEA_BENCH_DRIVER_CONTROL_COMMAND_ESTOP_CHOICE) {
            fault(d, now, SEA_BENCH_HEARTBEAT_FAULT_CODE_ESTOP_CHOICE);
        } else if (d->state == SEA_ENABLED) {
            d->state = SEA_DISABLED;
            d->has_sp = 0; /* rule 7: DISABLE forgets the setpoint */
            event(d, now, "disabled", 0, 0);
        }
        heartbeat(d, now, out);
        return;
    }
#ifdef SEA_MUTANT_REPLAY /* deliberately broken build: a replayed ENABLE of this session is taken */
    if (d->session == 0 || m.session != d->session) {
#else
    if (d->session == 0 || m.session != d->session || m.seq <= d->ctl_seq) {
#endif
        /* rule 3: another session's frame, or one this session already sent: never raises energy */
        d->control_rejected++;
        event(d, now, "control_refused", m.command, (int32_t)m.seq);
        return;
    }
    d->ctl_seq = m.seq;
    if (m.command == SEA_BENCH_DRIVER_CONTROL_COMMAND_ENABLE_CHOICE) {
        if (d->state == SEA_DISABLED) {
            d->state = SEA_ENABLED;
            if (!setpoint_fresh(d, now)) { /* rule 7: zero torque until a setpoint arrives */
#ifndef SEA_MUTANT_RESUME_OLD_SETPOINT /* deliberately broken build: ENABLE resumes an old tau_d */
                d->has_sp = 0;
#endif
                d->last_sp_ns = now;
                d->has_last_sp = 1;
            }
            if (!encoder_fresh(d, now)) {
                d->last_enc_ns = now;
                d->has_last_enc = 1;
            }
            event(d, now, "enabled", 0, 0);
        } else {
            event(d, now, "enable_refused", (int32_t)d->state, d->fault_code);
        }
    } else if (m.command == SEA_BENCH_DRIVER_CONTROL_COMMAND_CLEAR_FAULT_CHOICE && d->state == SEA_FAULT) {
        int cause = 0;
        if (d->fault_code == SEA_BENCH_HEARTBEAT_FAULT_CODE_SETPOINT_TIMEOUT_CHOICE
            || d->fault_code == SEA_BENCH_HEARTBEAT_FAULT_CODE_SETPOINT_INVALID_CHOICE)
            cause = !setpoint_fresh(d, now);
        else if (d->fault_code == SEA_BENCH_HEARTBEAT_FAULT_CODE_ENCODER_TIMEOUT_CHOICE)
            cause = !encoder_fresh(d, now);
        if (cause) {
            event(d, now, "clear_refused", d->fault_code, 0);
        } else {
            event(d, now, "fault_cleared", d->fault_code, 0);
            d->state = SEA_DISABLED;
            d->fault_code = SEA_BENCH_HEARTBEAT_FAULT_CODE_NONE_CHOICE;
        }
    }
    heartbeat(d, now, out);
}

/* ------------------------------------------------------------------ parameters */
static float param_value(const sea_config_t *c, uint8_t id)
{
    switch (id) {
    case 1: return c->eps_inv;
    case 2: return c->tau_max;
    case 3: return c->J;
    case 4: return c->b;
    case 5: return c->k;
    case 6: return c->setpoint_timeout_s;
    case 7: return c->encoder_timeout_s;
    case 8: return c->feedforward ? 1.0f : 0.0f;
    case 9: return c->rate_cutoff_hz;
    case 10: return (float)c->counts_per_rev;
    case 11: return (float)c->e2e_max_delta;
    case 12: return (float)c->telemetry_decimation;
    case 13: return c->q11;
    case 14: return c->q12;
    case 15: return c->q22;
    case 16: return (float)c->lockstep_period;
    case 17: return c->pd_kp;
    case 18: return c->pd_kd;
    case 19: return c->dob_cutoff_hz;
    case 20: return (float)c->controller_kind;
    default: return 0.0f;
    }
}

static void set_param(sea_config_t *c, uint8_t id, double v)
{
    switch (id) {
    case 1: c->eps_inv = (float)v; break;
    case 2: c->tau_max = (float)v; break;
    case 3: c->J = (float)v; break;
    case 4: c->b = (float)v; break;
    case 5: c->k = (float)v; break;
    case 6: c->setpoint_timeout_s = (float)v; break;
    case 7: c->encoder_timeout_s = (float)v; break;
    case 8: c->feedforward = (uint8_t)(v != 0.0); break;
    case 9: c->rate_cutoff_hz = (float)v; break;
    case 10: c->counts_per_rev = (uint32_t)v; break;
    case 11: c->e2e_max_delta = (uint8_t)v; break;
    case 12: c->telemetry_decimation = (uint32_t)v; break;
    case 13: c->q11 = (float)v; break;
    case 14: c->q12 = (float)v; break;
    case 15: c->q22 = (float)v; break;
    case 16: c->lockstep_period = (uint32_t)v; break;
    case 17: c->pd_kp = (float)v; break;
    case 18: c->pd_kd = (float)v; break;
    case 19: c->dob_cutoff_hz = (float)v; break;
    case 20: c->controller_kind = (uint8_t)v; break;
    default: break;
    }
}

/* rule 9: only in range; 1 if value is acceptable for parameter id */
static int param_in_range(uint8_t id, double v)
{
    const param_range_t *p = &PARAMS[id];
    if (!isfinite(v) || !(p->lo <= v && v <= p->hi))
        return 0;
    switch (p->kind) {
    case K_BOOL: return v == 0.0 || v == 1.0;
    case K_INT: return v == floor(v);
    case K_POW2: {
        uint32_t n = (uint32_t)v;
        return (double)n == v && (n & (n - 1u)) == 0u;
    }
    default: return 1;
    }
}

static void on_param(sea_driver_t *d, const uint8_t *data, uint8_t len, int64_t now, sea_out_t *out)
{
    struct sea_bench_param_set_t m;
    struct sea_bench_param_ack_t a;
    sea_frame_t *f;
    int32_t seq;
    uint8_t result;
    float echo;
    if (len != 8) {
        d->param_rejected++;
        return;
    }
    sea_bench_param_set_unpack(&m, data, len);
    seq = ((int32_t)m.seq_high << 4) | m.alive_counter;
    if (!(d->session != 0 && seq > d->param_seq
          && sea_e2e_crc(data, 8, SEA_PARAM_SET_E2E_DATA_ID, d->cfg.node_id, (uint8_t)(d->session & 0xFFu), 0)
                 == data[0])) {
        d->param_rejected++;
        result = SEA_BENCH_PARAM_ACK_RESULT_BAD_FRAME_CHOICE;
    } else {
        d->param_seq = seq;
        if (m.param_id < 1 || m.param_id >= SEA_N_PARAMS) {
            result = SEA_BENCH_PARAM_ACK_RESULT_UNKNOWN_PARAM_CHOICE;
        } else if (d->state != SEA_DISABLED) {
            result = SEA_BENCH_PARAM_ACK_RESULT_NOT_DISABLED_CHOICE;
        } else if (!param_in_range(m.param_id, (double)m.value)) {
            result = SEA_BENCH_PARAM_ACK_RESULT_OUT_OF_RANGE_CHOICE;
        } else {
            const sea_config_t old = d->cfg;
            set_param(&d->cfg, m.param_id, (double)m.value);
            result = SEA_BENCH_PARAM_ACK_RESULT_OK_CHOICE;
            if (rebuild(d) != 0) { /* e.g. a Q not positive definite with the other entries */
                d->cfg = old;
                rebuild(d);
                result = SEA_BENCH_PARAM_ACK_RESULT_OUT_OF_RANGE_CHOICE;
            }
        }
    }
    if (result == SEA_BENCH_PARAM_ACK_RESULT_UNKNOWN_PARAM_CHOICE || result == SEA_BENCH_PARAM_ACK_RESULT_BAD_FRAME_CHOICE
        || m.param_id < 1 || m.param_id >= SEA_N_PARAMS)
        echo = isfinite(m.value) ? m.value : 0.0f; /* the request's value, as the DBC says */
    else
        echo = param_value(&d->cfg, m.param_id);
    if (result != SEA_BENCH_PARAM_ACK_RESULT_OK_CHOICE)
        event(d, now, "param_refused", m.param_id, result);
    f = push(out, frame_id(d, SEA_PARAM_ACK_CLASS));
    if (!f)
        return;
    memset(&a, 0, sizeof a);
    a.alive_counter = d->ack_counter;
    d->ack_counter = (uint8_t)((d->ack_counter + 1u) & 0x0Fu);
    a.param_id = m.param_id;
    a.result = result;
    a.value = echo;
    sea_bench_param_ack_pack(f->data, &a, 8);
    seal(d, f, SEA_PARAM_ACK_E2E_DATA_ID, d->session);
}

/* ------------------------------------------------------------------ entry points */
void sea_driver_on_frame(sea_driver_t *d, uint16_t id, const uint8_t *data, uint8_t len, int64_t now_ns,
                         int64_t received_ns, sea_out_t *out)
{
    const uint32_t cls = (uint32_t)id >> 4;
    if (id > 0x7FFu || (id & 0x0Fu) != d->cfg.node_id) {
        d->foreign_frames++;
        return;
    }
    switch (cls) {
    case SEA_ENCODER_FEEDBACK_CLASS: on_encoder(d, data, len, now_ns, received_ns, out); break;
    case SEA_TORQUE_SETPOINT_CLASS: on_setpoint(d, data, len, now_ns, received_ns, out); break;
    case SEA_DRIVER_CONTROL_CLASS: on_control(d, data, len, now_ns, out); break;
    case SEA_PARAM_SET_CLASS: on_param(d, data, len, now_ns, out); break;
    case SEA_MOTOR_COMMAND_CLASS:
    case SEA_PARAM_ACK_CLASS:
    case SEA_DRIVER_TELEMETRY_CLASS:
    case SEA_HEARTBEAT_CLASS: break; /* our own ids */
    default: d->foreign_frames++; break;
    }
}

void sea_driver_poll(sea_driver_t *d, int64_t now_ns, sea_out_t *out)
{
    check_watchdogs(d, now_ns);
    if (!d->has_last_hb || now_ns - d->last_hb_ns >= d->cfg.heartbeat_period_ns)
        heartbeat(d, now_ns, out);
}

void sea_driver_shutdown(sea_driver_t *d, int64_t now_ns, sea_out_t *out)
{
    if (d->state == SEA_ENABLED) {
        d->state = SEA_DISABLED;
        d->has_sp = 0;
        event(d, now_ns, "disabled", 1, 0);
    }
    heartbeat(d, now_ns, out);
}
