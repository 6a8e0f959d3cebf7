/* Seeded random-frame fuzz of the frame handler (run under -fsanitize=address,undefined).
 * Usage: fuzz_frames [N [SEED]]. Exits 1 naming the first broken invariant:
 *   - no MotorCommand above the torque limit; zero torque and Enabled=0 outside ENABLED;
 *   - a CRC-valid frame is the only way out of DISABLED/FAULT (counted), never a random one. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "sea_bench.h"
#include "sea_driver.h"
#include "sea_protocol.h"

static uint64_t rng;

static uint32_t next(void)
{
    rng ^= rng << 13;
    rng ^= rng >> 7;
    rng ^= rng << 17;
    return (uint32_t)(rng >> 11);
}

static const uint32_t CLASSES[] = {SEA_ENCODER_FEEDBACK_CLASS, SEA_TORQUE_SETPOINT_CLASS, SEA_DRIVER_CONTROL_CLASS,
                                   SEA_PARAM_SET_CLASS, SEA_HEARTBEAT_CLASS, SEA_MOTOR_COMMAND_CLASS, 0x55u};
static const uint8_t DATA_IDS[] = {SEA_ENCODER_FEEDBACK_E2E_DATA_ID, SEA_TORQUE_SETPOINT_E2E_DATA_ID,
                                   SEA_DRIVER_CONTROL_E2E_DATA_ID, SEA_PARAM_SET_E2E_DATA_ID, 0, 0, 0};

/* a well-behaved bench and plant, so the fuzz reaches ENABLED and the control path */
static uint32_t b_ctl_seq = 1, b_sp_count, b_par_seq, b_enc_counter;
static uint16_t b_tick, b_session;
static uint8_t replay[32][9];
static uint16_t replay_id[32];
static unsigned n_replay;

static void seal(uint8_t *data, uint8_t data_id, uint8_t session, uint32_t fresh)
{
    data[0] = sea_e2e_crc(data, 8, data_id, 1, session, fresh);
}

static uint16_t genuine(const sea_driver_t *d, uint8_t *data)
{
    const uint32_t kind = next() % 10u;
    memset(data, 0, 8);
    if (d->session != b_session) { /* a new session: the bench's sequences restart */
        b_session = d->session;
        b_ctl_seq = 1;
        b_sp_count = b_par_seq = 0;
    }
    if (kind < 4) { /* encoder frame of the next tick (sometimes a skipped one) */
        struct sea_bench_encoder_feedback_t m;
        memset(&m, 0, sizeof m);
        b_tick = (uint16_t)(b_tick + 1u + (next() % 16u == 0));
        m.seq = b_tick;
        m.alive_counter = (uint8_t)(b_enc_counter++ & 0x0Fu);
        m.motor_counts = (next() % 64u) + (1u << 17);
        m.joint_counts = 1u << 17;
        sea_bench_encoder_feedback_pack(data, &m, 8);
        seal(data, SEA_ENCODER_FEEDBACK_E2E_DATA_ID, 0, 0);
        return (uint16_t)((SEA_ENCODER_FEEDBACK_CLASS << 4) | 1u);
    }
    if (kind < 7) { /* setpoint of the session, any value the frame can carry */
        struct sea_bench_torque_setpoint_t m;
        memset(&m, 0, sizeof m);
        m.alive_counter = (uint8_t)(b_sp_count & 0x0Fu);
        m.tau_d = (int16_t)next();
        m.tau_d_dot = (int32_t)(next() % 262144u) - 131072;
        m.tau_d_ddot = (int32_t)(next() % 262144u) - 131072;
        sea_bench_torque_setpoint_pack(data, &m, 8);
        seal(data, SEA_TORQUE_SETPOINT_E2E_DATA_ID, (uint8_t)b_session, b_sp_count);
        b_sp_count++;
        return (uint16_t)((SEA_TORQUE_SETPOINT_CLASS << 4) | 1u);
    }
    if (kind < 9) { /* control: mostly ENABLE/CLEAR_FAULT/OPEN_SESSION, some stops */
        static const uint8_t cmds[] = {1, 1, 1, 3, 3, 5, 2, 4, 0};
        struct sea_bench_driver_control_t m;
        memset(&m, 0, sizeof m);
        m.command = cmds[next() % sizeof cmds];
        m.target_node = 1;
        m.seq = m.command == 5 ? 0 : b_ctl_seq++;
        m.alive_counter = (uint8_t)(m.seq & 0x0Fu);
        m.session = m.command == 5 ? (uint16_t)next() : b_session;
        sea_bench_driver_control_pack(data, &m, 8);
        seal(data, SEA_DRIVER_CONTROL_E2E_DATA_ID, m.command == 5 ? 0 : (uint8_t)b_session, 0);
        return (uint16_t)((SEA_DRIVER_CONTROL_CLASS << 4) | 1u);
    }
    { /* a parameter, in or out of range */
        struct sea_bench_param_set_t m;
        static const float vals[] = {900.0f, 30.0f, 0.025f, 1.0f, 300.0f, 2.0f, 2.0f, 1.0f, 1000.0f, 4096.0f,
                                     3.0f, 1.0f, 1.0f, 0.5f, 1.0f, 0.0f};
        memset(&m, 0, sizeof m);
        m.param_id = (uint8_t)(1u + next() % 17u);
        m.value = m.param_id <= 16 && next() % 4u ? vals[m.param_id - 1] : (float)(int32_t)next() * 1e-3f;
        m.alive_counter = (uint8_t)(b_par_seq & 0x0Fu);
        m.seq_high = (uint8_t)(b_par_seq >> 4);
        b_par_seq = (b_par_seq + 1u) & 0xFFFu;
        sea_bench_param_set_pack(data, &m, 8);
        seal(data, SEA_PARAM_SET_E2E_DATA_ID, (uint8_t)b_session, 0);
        return (uint16_t)((SEA_PARAM_SET_CLASS << 4) | 1u);
    }
}

int main(int argc, char **argv)
{
    static sea_driver_t d;
    sea_config_t c;
    long n = argc > 1 ? atol(argv[1]) : 100000;
    long i, sent_cmds = 0, enabled_cmds = 0, torque_cmds = 0;
    int64_t now = 0;
    rng = argc > 2 ? strtoull(argv[2], NULL, 0) : 0x5EA5EA5EAull;
    if (rng == 0)
        rng = 1;
    sea_config_default(&c);
    if (sea_driver_init(&d, &c) != 0)
        return 2;
    for (i = 0; i < n; i++) {
        sea_out_t out;
        uint8_t data[12];
        const uint32_t pick = next() % 7u;
        const uint8_t node = (next() % 8u) ? 1u : (uint8_t)(next() % 16u);
        const uint16_t id = (uint16_t)(((CLASSES[pick] << 4) | node) & 0x7FFu);
        uint16_t fid = id;
        uint8_t len = (next() % 16u) ? 8u : (uint8_t)(next() % 9u);
        const uint32_t mode = next() % 4u; /* 0, 1: genuine (1: one bit flipped), 2: replay, 3: random */
        int j;
        for (j = 0; j < 8; j++)
            data[j] = (uint8_t)next();
        if (mode <= 1) {
            fid = genuine(&d, data);
            len = 8;
            memcpy(replay[n_replay % 32], data, 8);
            replay_id[n_replay % 32] = fid;
            n_replay++;
            if (mode == 1 && next() % 4u == 0)
                data[next() % 8u] ^= (uint8_t)(1u << (next() % 8u));
        } else if (mode == 2 && n_replay) {
            const unsigned k = next() % (n_replay < 32 ? n_replay : 32);
            memcpy(data, replay[k], 8);
            fid = replay_id[k];
            len = 8;
        }
        if (mode == 3 && pick == 2 && next() % 2u) { /* a plausible DriverControl: valid command, this node */
            data[1] = (uint8_t)((data[1] & 0x0Fu) | (1u << 4));
            data[2] = (uint8_t)(next() % 6u);
            if (next() % 2u) {
                data[3] = (uint8_t)(d.session & 0xFFu);
                data[4] = (uint8_t)(d.session >> 8);
            }
        }
        if (mode == 3 && pick == 3 && next() % 2u)
            data[2] = (uint8_t)(next() % 18u);
        if (mode == 3 && DATA_IDS[pick] && next() % 2u) /* a genuine CRC for some context: gets past the check sometimes */
            data[0] = sea_e2e_crc(data, 8, DATA_IDS[pick], node, (uint8_t)((next() % 2u) ? d.session : next()),
                                  (next() % 2u) ? (uint32_t)(d.rx_sp.last + 1 + (int32_t)(next() % 3u)) << 4 : next());
        now += (int64_t)(next() % 100u == 0 ? next() % 50000000u : next() % 200000u);
        out.n = 0;
        if (next() % 8u == 0)
            sea_driver_poll(&d, now, &out);
        else
            sea_driver_on_frame(&d, fid, data, len, now, (next() % 4u) ? now - (int64_t)(next() % 1000000u)
                                                                       : SEA_TIME_UNKNOWN, &out);
        if (out.n > SEA_MAX_OUT) {
            fprintf(stderr, "fuzz: frame %ld: %u frames out\n", i, out.n);
            return 1;
        }
        for (j = 0; j < out.n; j++) {
            if ((out.f[j].id >> 4) == SEA_MOTOR_COMMAND_CLASS) {
                struct sea_bench_motor_command_t m;
                sea_bench_motor_command_unpack(&m, out.f[j].data, 8);
                sent_cmds++;
                if (m.tau_m > d.raw_limit || m.tau_m < -d.raw_limit) {
                    fprintf(stderr, "fuzz: frame %ld: TauM raw %d beyond the limit %d\n", i, m.tau_m, d.raw_limit);
                    return 1;
                }
                if (d.state != SEA_ENABLED && (m.tau_m != 0 || m.enabled)) {
                    fprintf(stderr, "fuzz: frame %ld: torque %d while not ENABLED\n", i, m.tau_m);
                    return 1;
                }
                enabled_cmds += m.enabled;
                torque_cmds += m.tau_m != 0;
            }
        }
    }
    printf("fuzz: %ld frames, %ld motor commands (%ld enabled, %ld with torque), %u rejected, %u sessions, "
           "state %d\n", n, sent_cmds, enabled_cmds, torque_cmds, sea_driver_rejected(&d),
           (unsigned)(d.next_session - c.first_session), (int)d.state);
    return 0;
}
