/*
 * servo_example.c: a haptic device's servo loop on the volspring bridge.
 *
 * Each servo tick (about 1 kHz) reads the device, maps it into the model's
 * frame, takes the replies that have arrived, renders the newest force (or
 * zero when the bridge has gone quiet), and sends this tick's position.
 * Nothing in the tick blocks: the force rendered is the answer to an
 * earlier tick's position, at most one round trip old (docs/haptics.md).
 *
 * Without a device SDK it compiles against a stub hand that presses the
 * model's top and lets go (the functions marked DEVICE SDK):
 *   make -C examples/haptics            (or)
 *   cc -std=c99 -O2 -Wall -Iinclude examples/haptics/servo_example.c -lm -o servo_example
 * With OpenHaptics (3D Systems Touch / Phantom), the scheduler callback:
 *   cc -std=c99 -O2 -DWITH_OPENHAPTICS -Iinclude examples/haptics/servo_example.c -lHD -lm -o servo_example
 * CHAI3D, the Novint Falcon's SDK or Haply's Inverse3 SDK: call servo_tick()
 * from their haptic thread and fill the three DEVICE SDK functions.
 *
 * Run the bridge first (`volspring haptics --model cube`), then
 *   ./servo_example --seconds 5 --origin 0,0,0.06 --scale 1
 * --origin: the model point (m) the device's workspace centre maps to;
 * --scale: model metres per device metre.
 */
#include "volspring_haptics.h"

#include <stdlib.h>

/* ------------------------------------------------------------------ frames */
/* model = origin + scale * R * device (m); the force back is
 * F_device = scale * R^T * F_model, so that F_device . v_device equals
 * F_model . v_model: the mapping neither makes nor eats energy, and a
 * passive tissue stays passive in the hand at any workspace scale. */
typedef struct {
    double scale;
    double R[3][3];
    double origin[3];
} frame_map;

static void device_to_model(const frame_map *m, const double dev[3], double model[3]) {
    for (int i = 0; i < 3; i++) {
        model[i] = m->origin[i];
        for (int j = 0; j < 3; j++) model[i] += m->scale * m->R[i][j] * dev[j];
    }
}

static void force_to_device(const frame_map *m, const double f[3], double dev[3]) {
    for (int j = 0; j < 3; j++) {
        dev[j] = 0.0;
        for (int i = 0; i < 3; i++) dev[j] += m->scale * m->R[i][j] * f[i];
    }
}

/* OpenHaptics and the Falcon's SDK: x right, y up, z toward the user.
 * The model: z up. So model x = x, model y = -z, model z = y. (CHAI3D's
 * frame is x toward the user, y right, z up: there R is
 * {{0,1,0},{-1,0,0},{0,0,1}}.) Check your device by moving the handle up
 * and watching the printed model position rise in z. */
static const double Y_UP_TO_Z_UP[3][3] = {{1, 0, 0}, {0, 0, -1}, {0, 1, 0}};

/* ------------------------------------------------------------------ DEVICE SDK */
#ifdef WITH_OPENHAPTICS
#include <HD/hd.h>

/* DEVICE SDK: the handle's position, m, in the device's frame. */
static void device_position_m(double p[3]) {
    double mm[3];
    hdGetDoublev(HD_CURRENT_POSITION, mm); /* OpenHaptics reports mm */
    for (int i = 0; i < 3; i++) p[i] = mm[i] * 1e-3;
}
/* DEVICE SDK: the buttons, one bit each. */
static uint32_t device_buttons(void) {
    HDint b = 0;
    hdGetIntegerv(HD_CURRENT_BUTTONS, &b);
    return (uint32_t)b;
}
/* DEVICE SDK: render a force, N, in the device's frame. */
static void device_set_force(const double f[3]) { hdSetDoublev(HD_CURRENT_FORCE, f); }
#else
/* A stub hand, so the example runs without a device: the handle starts at
 * the workspace centre and presses 6 mm down (device -y) and back, a
 * raised cosine of 2 s, repeated. */
static double stub_time_s;
static double stub_last_force[3];

static void device_position_m(double p[3]) {
    const double travel = 0.006, period = 2.0;
    double phase = fmod(stub_time_s, period) / period;
    p[0] = 0.0;
    p[1] = -travel * 0.5 * (1.0 - cos(2.0 * 3.14159265358979323846 * phase));
    p[2] = 0.0;
}
static uint32_t device_buttons(void) { return 0; }
static void device_set_force(const double f[3]) { memcpy(stub_last_force, f, sizeof stub_last_force); }
#endif

/* ------------------------------------------------------------------ the servo tick */
typedef struct {
    vsh_client client;
    frame_map map;
    double watchdog_s;   /* render zero when no reply is newer than this, s */
    uint64_t ticks, replies, zero_ticks, contact_ticks, last_seq, latency_n;
    double max_force, latency_sum_s, latency_max_s;
} servo;

/* One tick: never blocks. */
static void servo_tick(servo *s) {
    double dev[3], model[3], f[3], f_dev[3];
    device_position_m(dev);
    device_to_model(&s->map, dev, model);
    s->replies += (uint64_t)vsh_poll(&s->client);
    if (s->client.last_ns != 0 && s->client.last.sequence != s->last_seq) {
        /* the device's own clock, echoed: send to receive */
        double latency = (double)(s->client.last_ns - s->client.last.device_time_ns) * 1e-9;
        s->latency_sum_s += latency;
        s->latency_n++;
        if (latency > s->latency_max_s) s->latency_max_s = latency;
        s->last_seq = s->client.last.sequence;
    }
    vsh_force_or_zero(&s->client, s->watchdog_s, f);
    force_to_device(&s->map, f, f_dev);
    device_set_force(f_dev);
    double n = sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]);
    if (n > s->max_force) s->max_force = n;
    s->zero_ticks += n == 0.0;
    s->contact_ticks += (s->client.last.status & VSH_STATUS_CONTACT) != 0;
    vsh_send(&s->client, model, device_buttons(), 0);
    s->ticks++;
}

#ifdef WITH_OPENHAPTICS
static HDCallbackCode HDCALLBACK servo_callback(void *data) {
    hdBeginFrame(hdGetCurrentDevice());
    servo_tick((servo *)data);
    hdEndFrame(hdGetCurrentDevice());
    return HD_CALLBACK_CONTINUE;
}
#endif

static int parse3(const char *text, double v[3]) {
    return sscanf(text, "%lf,%lf,%lf", &v[0], &v[1], &v[2]) == 3 && isfinite(v[0]) && isfinite(v[1]) &&
           isfinite(v[2]);
}

int main(int argc, char **argv) {
    const char *host = "127.0.0.1";
    int port = 7777;
    double seconds = 5.0;
    servo s;
    memset(&s, 0, sizeof s);
    s.map.scale = 1.0;
    memcpy(s.map.R, Y_UP_TO_Z_UP, sizeof s.map.R);
    s.map.origin[2] = 0.06;
    s.watchdog_s = 0.05;
    for (int i = 1; i + 1 < argc; i += 2) {
        const char *k = argv[i], *v = argv[i + 1];
        if (!strcmp(k, "--host")) host = v;
        else if (!strcmp(k, "--port")) port = atoi(v);
        else if (!strcmp(k, "--seconds")) seconds = atof(v);
        else if (!strcmp(k, "--scale")) s.map.scale = atof(v);
        else if (!strcmp(k, "--watchdog-ms")) s.watchdog_s = atof(v) * 1e-3;
        else if (!strcmp(k, "--origin")) {
            if (!parse3(v, s.map.origin)) {
                fprintf(stderr, "--origin %s: give three numbers in metres, e.g. 0,0,0.06\n", v);
                return 2;
            }
        } else {
            fprintf(stderr, "unknown option %s (options: --host --port --seconds --origin --scale --watchdog-ms)\n", k);
            return 2;
        }
    }
    if (port < 1 || port > 65535 || !(seconds > 0) || !(s.map.scale > 0) || !(s.watchdog_s > 0)) {
        fprintf(stderr, "--port must be 1-65535; --seconds, --scale and --watchdog-ms positive\n");
        return 2;
    }
    if (vsh_open(&s.client, host, (uint16_t)port, 0.1) != VSH_OK) {
        fprintf(stderr, "cannot open a UDP socket to %s:%d\n", host, port);
        return 1;
    }
#ifdef WITH_OPENHAPTICS
    HHD hd = hdInitDevice(HD_DEFAULT_DEVICE);
    if (HD_DEVICE_ERROR(hdGetError())) {
        fprintf(stderr, "no haptic device (hdInitDevice failed)\n");
        return 1;
    }
    hdEnable(HD_FORCE_OUTPUT);
    HDSchedulerHandle h = hdScheduleAsynchronous(servo_callback, &s, HD_MAX_SCHEDULER_PRIORITY);
    hdStartScheduler();
    vsh_sleep_until_ns(vsh_now_ns() + (uint64_t)(seconds * 1e9));
    hdStopScheduler();
    hdUnschedule(h);
    hdDisableDevice(hd);
#else
    /* the stub's own 1 kHz clock in place of the SDK's scheduler */
    uint64_t start = vsh_now_ns();
    uint64_t n = (uint64_t)(seconds * 1000.0);
    for (uint64_t k = 0; k < n; k++) {
        stub_time_s = (double)k * 1e-3;
        servo_tick(&s);
        vsh_sleep_until_ns(start + (k + 1) * 1000000u);
    }
#endif
    vsh_release(&s.client);
    vsh_close(&s.client);
    uint64_t got = s.latency_n ? s.latency_n : 1;
    printf("ticks %llu replies %llu contact_ticks %llu zero_force_ticks %llu max_force_N %.6f "
           "latency_mean_us %.1f latency_max_us %.1f\n",
           (unsigned long long)s.ticks, (unsigned long long)s.replies, (unsigned long long)s.contact_ticks,
           (unsigned long long)s.zero_ticks, s.max_force, 1e6 * s.latency_sum_s / (double)got,
           1e6 * s.latency_max_s);
    return s.replies > 0 ? 0 : 1;
}
