/* The portable driver loop: the core over the HAL (include/sea_hal.h), as bench/driver/process.py. */
#include "sea_hal.h"

static int flush(sea_out_t *out)
{
    uint8_t i;
    int rc = 0;
    for (i = 0; i < out->n; i++)
        if (sea_hal_can_send(&out->f[i]) < 0)
            rc = -1;
    out->n = 0;
    return rc;
}

int sea_app_run(sea_driver_t *d, volatile int *stop, int64_t poll_ns, int spin)
{
    const int64_t t0 = sea_hal_now_ns();
    int64_t next_poll = 0;
    sea_out_t out;
    sea_frame_t fr;
    int64_t rec;
    out.n = 0;
    while (!*stop) {
        int64_t now = sea_hal_now_ns() - t0;
        int64_t wait = spin ? 0 : next_poll - now;
        int got = sea_hal_can_recv(&fr, &rec, wait > 0 ? wait : 0);
        if (got < 0)
            return got;
        now = sea_hal_now_ns() - t0;
        if (got > 0) {
            sea_driver_on_frame(d, fr.id, fr.data, fr.len, now, rec - t0, &out);
            flush(&out);
        }
        if (now >= next_poll) {
            next_poll = now + poll_ns;
            sea_driver_poll(d, now, &out);
            flush(&out);
        }
    }
    sea_driver_shutdown(d, sea_hal_now_ns() - t0, &out);
    flush(&out);
    return 0;
}
