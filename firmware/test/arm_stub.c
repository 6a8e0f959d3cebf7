/* Cortex-M4F link check: the core and the portable loop with a do-nothing HAL, as a board would link
 * them. The map file shows what the core pulls in from newlib (no malloc, printf or stdio). */
#include "sea_hal.h"

static volatile uint32_t ticks_us;

int sea_hal_can_send(const sea_frame_t *frame) { (void)frame; return 0; }
int sea_hal_can_recv(sea_frame_t *frame, int64_t *received_ns, int64_t timeout_ns)
{
    (void)frame; (void)received_ns; (void)timeout_ns;
    return 0;
}
int64_t sea_hal_now_ns(void) { return (int64_t)ticks_us++ * 1000; }
uint16_t sea_hal_random_u16(void) { return 0x5EA1u; }

static sea_driver_t drv;
static volatile int stop;

int main(void)
{
    sea_config_t cfg;
    sea_config_default(&cfg);
    if (sea_driver_init(&drv, &cfg) != 0)
        return 1;
    return sea_app_run(&drv, &stop, 1000000, 0);
}
