/*
 * exchange.c: send one device position to the bridge and print the reply,
 * to check a setup (and the protocol's C side, tests/test_haptics.py).
 *   ./exchange [--host H] [--port P] [--count N] [--rate HZ] x y z     (metres, model frame)
 * --rate paces the exchanges (default: back to back). Prints one line per reply:
 *   sequence device_time_ns bridge_time_ns fx fy fz status loop_rate_hz loop_steps round_trip_ns
 * (round trip: the datagram's send to its reply's arrival, on this clock).
 */
#include "volspring_haptics.h"

#include <stdlib.h>

int main(int argc, char **argv) {
    const char *host = "127.0.0.1";
    int port = 7777, count = 1, i = 1;
    double rate = 0.0;
    for (; i + 1 < argc && argv[i][0] == '-' && argv[i][1] == '-'; i += 2) {
        if (!strcmp(argv[i], "--host")) host = argv[i + 1];
        else if (!strcmp(argv[i], "--port")) port = atoi(argv[i + 1]);
        else if (!strcmp(argv[i], "--count")) count = atoi(argv[i + 1]);
        else if (!strcmp(argv[i], "--rate")) rate = atof(argv[i + 1]);
        else {
            fprintf(stderr, "unknown option %s\n", argv[i]);
            return 2;
        }
    }
    if (argc - i != 3 || port < 1 || port > 65535 || count < 1 || !(rate >= 0.0)) {
        fprintf(stderr, "usage: exchange [--host H] [--port P] [--count N] [--rate HZ] x y z   (m)\n");
        return 2;
    }
    double p[3], f[3];
    for (int k = 0; k < 3; k++) p[k] = strtod(argv[i + k], NULL);
    vsh_client c;
    if (vsh_open(&c, host, (uint16_t)port, 0.5) != VSH_OK) {
        fprintf(stderr, "cannot open a UDP socket to %s:%d\n", host, port);
        return 1;
    }
    int rc = VSH_OK;
    uint64_t start = vsh_now_ns();
    for (int k = 0; k < count && rc == VSH_OK; k++) {
        if (rate > 0.0) {
            vsh_sleep_until_ns(start + (uint64_t)((double)k * 1e9 / rate));
        }
        vsh_reply r;
        rc = vsh_exchange(&c, p, 0, f, &r);
        if (rc == VSH_OK)
            printf("%llu %llu %llu %.17g %.17g %.17g %u %.3f %lu %llu\n", (unsigned long long)r.sequence,
                   (unsigned long long)r.device_time_ns, (unsigned long long)r.bridge_time_ns, r.force[0],
                   r.force[1], r.force[2], (unsigned)r.status, (double)r.loop_rate_hz, (unsigned long)r.loop_steps,
                   (unsigned long long)(c.last_ns - r.device_time_ns));
    }
    if (rc == VSH_REFUSED) fprintf(stderr, "refused (code %u): %s\n", (unsigned)c.error_code, c.error);
    else if (rc == VSH_TIMEOUT) fprintf(stderr, "no reply from %s:%d within 0.5 s\n", host, port);
    else if (rc == VSH_NOT_FINITE) fprintf(stderr, "the position must be finite\n");
    vsh_close(&c);
    return rc == VSH_OK ? 0 : 1;
}
