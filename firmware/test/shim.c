/* ctypes shim (tests/test_firmware.py, benchmarks/bench_firmware.py): flat entry points into the core. */
#include <string.h>

#include "sea_driver.h"

size_t sea_shim_sizeof(void) { return sizeof(sea_driver_t); }

int sea_shim_init(sea_driver_t *d, int node_id, double rate_hz, int first_session)
{
    sea_config_t c;
    sea_config_default(&c);
    c.node_id = (uint8_t)node_id;
    c.control_rate_hz = rate_hz;
    c.first_session = (uint16_t)first_session;
    return sea_driver_init(d, &c);
}

int sea_shim_state(const sea_driver_t *d) { return (int)d->state; }
int sea_shim_fault_code(const sea_driver_t *d) { return (int)d->fault_code; }
int sea_shim_session(const sea_driver_t *d) { return (int)d->session; }
unsigned sea_shim_rejected(const sea_driver_t *d) { return sea_driver_rejected(d); }
unsigned sea_shim_late_cycles(const sea_driver_t *d) { return d->late_cycles; }

static int copy_out(const sea_out_t *o, uint16_t *ids, uint8_t *data)
{
    int i;
    for (i = 0; i < o->n; i++) {
        ids[i] = o->f[i].id;
        memcpy(data + 8 * i, o->f[i].data, 8);
    }
    return o->n;
}

int sea_shim_on_frame(sea_driver_t *d, int id, const uint8_t *data, int len, long long now_ns, long long rec_ns,
                      int rec_known, uint16_t *ids, uint8_t *out_data)
{
    sea_out_t o;
    o.n = 0;
    sea_driver_on_frame(d, (uint16_t)id, data, (uint8_t)len, now_ns, rec_known ? rec_ns : SEA_TIME_UNKNOWN, &o);
    return copy_out(&o, ids, out_data);
}

int sea_shim_poll(sea_driver_t *d, long long now_ns, uint16_t *ids, uint8_t *out_data)
{
    sea_out_t o;
    o.n = 0;
    sea_driver_poll(d, now_ns, &o);
    return copy_out(&o, ids, out_data);
}

int sea_shim_shutdown(sea_driver_t *d, long long now_ns, uint16_t *ids, uint8_t *out_data)
{
    sea_out_t o;
    o.n = 0;
    sea_driver_shutdown(d, now_ns, &o);
    return copy_out(&o, ids, out_data);
}

/* One controller evaluation: out = tau_m, tau_qp, V, psi0, psi1, e, e_dot; flags = active, saturated. */
int sea_shim_clf(double J, double b, double k, double eps, double tau_max, double q11, double q12, double q22,
                 float th, float thd, float tau_d, float tau_d_dot, float tau_d_ddot, float *out, uint8_t *flags)
{
    sea_clf_t c;
    sea_clf_result_t r;
    if (sea_clf_init(&c, J, b, k, eps, tau_max, q11, q12, q22) != 0)
        return -1;
    sea_clf_solve(&c, th, thd, tau_d, tau_d_dot, tau_d_ddot, &r);
    out[0] = r.tau_m; out[1] = r.tau_qp; out[2] = r.V; out[3] = r.psi0; out[4] = r.psi1; out[5] = r.e;
    out[6] = r.e_dot;
    flags[0] = r.active;
    flags[1] = r.saturated;
    return 0;
}

/* n controller steps on a fixed state sequence (benchmark: time per step without ctypes overhead). */
float sea_shim_clf_loop(long n)
{
    sea_clf_t c;
    sea_clf_result_t r;
    sea_rate_t rate;
    float acc = 0.0f;
    long i;
    sea_clf_init(&c, 0.025, 1.0, 300.0, 1.0 / 900.0, 30.0, 1.0, 0.0, 1.0);
    sea_rate_init(&rate, 2e-4, 1000.0);
    for (i = 0; i < n; i++) {
        const float th = sea_theta_delta((uint32_t)(i * 7) & 0x3FFFFu, 0u, 1u << 18);
        sea_clf_solve(&c, th, sea_rate_update(&rate, th, 1), 5.0f, 0.0f, 0.0f, &r);
        acc += r.tau_m;
    }
    return acc;
}

unsigned sea_shim_foreign(const sea_driver_t *d) { return d->foreign_frames; }

/* The held setpoint (tau_d, dot, ddot): 1, or 0 when there is none (zero torque). */
int sea_shim_tau_d(const sea_driver_t *d, float *out)
{
    out[0] = d->sp_tau;
    out[1] = d->sp_dot;
    out[2] = d->sp_ddot;
    return d->has_sp;
}

/* The configuration in ParamId order 1..16 (out[0]: node id). */
void sea_shim_config(const sea_driver_t *d, double *out)
{
    const sea_config_t *c = &d->cfg;
    out[0] = c->node_id;
    out[1] = c->eps_inv; out[2] = c->tau_max; out[3] = c->J; out[4] = c->b; out[5] = c->k;
    out[6] = c->setpoint_timeout_s; out[7] = c->encoder_timeout_s; out[8] = c->feedforward;
    out[9] = c->rate_cutoff_hz; out[10] = c->counts_per_rev; out[11] = c->e2e_max_delta;
    out[12] = c->telemetry_decimation; out[13] = c->q11; out[14] = c->q12; out[15] = c->q22;
    out[16] = c->lockstep_period;
    out[17] = c->pd_kp; out[18] = c->pd_kd; out[19] = c->dob_cutoff_hz; out[20] = c->controller_kind;
}

/* Initialise from a full configuration: v as sea_shim_config's out (v[0] node id, 21 values). */
int sea_shim_init_full(sea_driver_t *d, const double *v, double rate_hz, double heartbeat_s, int first_session)
{
    sea_config_t c;
    sea_config_default(&c);
    c.node_id = (uint8_t)v[0];
    c.eps_inv = (float)v[1]; c.tau_max = (float)v[2]; c.J = (float)v[3]; c.b = (float)v[4]; c.k = (float)v[5];
    c.setpoint_timeout_s = (float)v[6]; c.encoder_timeout_s = (float)v[7]; c.feedforward = (uint8_t)(v[8] != 0.0);
    c.rate_cutoff_hz = (float)v[9]; c.counts_per_rev = (uint32_t)v[10]; c.e2e_max_delta = (uint8_t)v[11];
    c.telemetry_decimation = (uint32_t)v[12]; c.q11 = (float)v[13]; c.q12 = (float)v[14]; c.q22 = (float)v[15];
    c.lockstep_period = (uint32_t)v[16];
    c.pd_kp = (float)v[17]; c.pd_kd = (float)v[18]; c.dob_cutoff_hz = (float)v[19];
    c.controller_kind = (uint8_t)v[20];
    c.control_rate_hz = rate_hz;
    c.heartbeat_period_ns = (int64_t)(heartbeat_s * 1e9);
    c.first_session = (uint16_t)first_session;
    return sea_driver_init(d, &c);
}

/* late, decode errors, bad sequence, invalid setpoints, control rejected, param rejected, foreign, commands */
void sea_shim_counters(const sea_driver_t *d, unsigned *out)
{
    out[0] = d->late_cycles; out[1] = d->decode_errors; out[2] = d->bad_sequence; out[3] = d->invalid_setpoints;
    out[4] = d->control_rejected; out[5] = d->param_rejected; out[6] = d->foreign_frames; out[7] = d->commands;
}
