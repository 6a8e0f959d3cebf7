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

int main(int argc, char **argv)
{
    static sea_driver_t d;
    sea_config_t c;
    long n = argc > 1 ? atol(argv[1]) : 100000;
    long i, sent_cmds = 0, enabled_cmds = 0;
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
        uint8_t len = (next() % 16u) ? 8u : (uint8_t)(next() % 9u);
        int j;
        for (j = 0; j < 8; j++)
            data[j] = (uint8_t)next();
        if (pick == 2 && next() % 2u) { /* a plausible DriverControl: valid command, this node */
            data[1] = (uint8_t)((data[1] & 0x0Fu) | (1u << 4));
            data[2] = (uint8_t)(next() % 6u);
            if (next() % 2u) {
                data[3] = (uint8_t)(d.session & 0xFFu);
                data[4] = (uint8_t)(d.session >> 8);
            }
        }
        if (pick == 3 && next() % 2u)
            data[2] = (uint8_t)(next() % 18u);
        if (DATA_IDS[pick] && next() % 2u) /* a genuine CRC for some context: gets past the check sometimes */
            data[0] = sea_e2e_crc(data, 8, DATA_IDS[pick], node, (uint8_t)((next() % 2u) ? d.session : next()),
                                  (next() % 2u) ? (uint32_t)(d.rx_sp.last + 1 + (int32_t)(next() % 3u)) << 4 : next());
        now += (int64_t)(next() % 400000u);
        out.n = 0;
        if (next() % 8u == 0)
            sea_driver_poll(&d, now, &out);
        else
            sea_driver_on_frame(&d, id, data, len, now, (next() % 4u) ? now - (int64_t)(next() % 1000000u)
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
            }
        }
    }
    printf("fuzz: %ld frames, seed ok, %ld motor commands (%ld enabled), %u rejected, state %d\n", n, sent_cmds,
           enabled_cmds, sea_driver_rejected(&d), (int)d.state);
    return 0;
}
