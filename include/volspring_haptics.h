/*
 * volspring_haptics.h: a device's side of the volspring haptic bridge
 * (`volspring haptics`), protocol version 1. One header, C99, no
 * dependencies beyond the system's sockets (POSIX, or Winsock on Windows:
 * link ws2_32). The protocol is in docs/haptics.md; this is the C twin of
 * python/volspring/haptics/protocol.py.
 *
 *   vsh_client c;
 *   if (vsh_open(&c, "127.0.0.1", 7777, 0.1) != VSH_OK) ...
 *   double pos[3] = {0.0, 0.0, 0.055}, force[3];   // m in, N out
 *   vsh_exchange(&c, pos, 0, force, NULL);          // blocks up to the timeout
 *
 * In a servo callback do not block: vsh_send() this tick's position,
 * vsh_poll() the replies that arrived, render vsh_force_or_zero(), which
 * is zero when no reply came within the client's watchdog
 * (examples/haptics/servo_example.c).
 *
 * Everything is `static inline`: include it in as many files as you like.
 * Include it first (or compile with -D_POSIX_C_SOURCE=200809L) so that
 * clock_gettime and getaddrinfo are declared under -std=c99.
 */
#ifndef VOLSPRING_HAPTICS_H
#define VOLSPRING_HAPTICS_H

#if !defined(_WIN32) && !defined(_POSIX_C_SOURCE)
#define _POSIX_C_SOURCE 200809L
#endif

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#ifdef _WIN32
#include <winsock2.h>
#include <ws2tcpip.h>
#include <windows.h>
typedef SOCKET vsh_socket;
#define VSH_BAD_SOCKET INVALID_SOCKET
#else
#include <errno.h>
#include <netdb.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/types.h>
#include <time.h>
#include <unistd.h>
typedef int vsh_socket;
#define VSH_BAD_SOCKET (-1)
#endif

#define VSH_VERSION 1
#define VSH_DEVICE 1
#define VSH_FORCE 2
#define VSH_ERROR 3
#define VSH_DEVICE_BYTES 56
#define VSH_FORCE_BYTES 64

/* DEVICE flags */
#define VSH_FLAG_RELEASE 0x0001u /* lift the tool; the reply's force is zero */
#define VSH_FLAG_RESET 0x0002u   /* bring a faulted loop back to rest and resume */

/* FORCE status bits */
#define VSH_STATUS_CONTACT 0x0001u       /* the tool touches the surface */
#define VSH_STATUS_FORCE_LIMITED 0x0002u /* a force or force-rate limit cut this force */
#define VSH_STATUS_WATCHDOG 0x0004u      /* this device fell silent past the bridge's watchdog: tool released */
#define VSH_STATUS_FAULT 0x0008u         /* the loop is halted on a fault (force zero) until a RESET */
#define VSH_STATUS_BUSY 0x0010u          /* another device drives the tool (force zero) */
#define VSH_STATUS_NO_LOOP 0x0020u       /* no loop runs (force zero) */

/* Return codes (negative: failure) */
#define VSH_OK 0
#define VSH_TIMEOUT (-1)    /* no reply within the timeout: render zero */
#define VSH_BAD_MAGIC (-2)  /* not a volspring haptics datagram */
#define VSH_BAD_VERSION (-3)
#define VSH_BAD_TYPE (-4)
#define VSH_BAD_LENGTH (-5)
#define VSH_NOT_FINITE (-6)
#define VSH_REFUSED (-7)    /* the bridge answered ERROR: see vsh_client.error */
#define VSH_SOCKET (-8)     /* a socket call failed */

/* One FORCE reply. */
typedef struct {
    uint64_t sequence;       /* of the DEVICE datagram answered */
    uint64_t device_time_ns; /* echoed from it */
    uint64_t bridge_time_ns; /* ns since the bridge started, when it read the loop for this reply */
    double force[3];         /* N, on the device, model frame */
    uint16_t status;         /* VSH_STATUS_* */
    float loop_rate_hz;      /* the loop's achieved rate */
    uint32_t loop_steps;     /* the loop's step count, mod 2^32 */
} vsh_reply;

typedef struct {
    vsh_socket fd;
    uint64_t sequence;      /* of the last DEVICE datagram sent */
    double timeout_s;       /* of vsh_exchange */
    vsh_reply last;         /* the newest reply (largest sequence) */
    uint64_t last_ns;       /* vsh_now_ns() when it arrived; 0: none yet */
    uint16_t error_code;    /* of the last ERROR reply */
    uint64_t error_sequence; /* the sequence it refused */
    char error[112];        /* its text, NUL-terminated */
} vsh_client;

/* ---------------------------------------------------------------- clock */
static inline uint64_t vsh_now_ns(void) {
#ifdef _WIN32
    LARGE_INTEGER f, c;
    QueryPerformanceFrequency(&f);
    QueryPerformanceCounter(&c);
    return (uint64_t)((double)c.QuadPart * 1e9 / (double)f.QuadPart);
#else
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
#endif
}

/* Sleeps until vsh_now_ns() reaches `deadline_ns` (returns at once if it
 * has): for a client that keeps its own servo clock (a device SDK's
 * scheduler does not need it). Windows: Sleep() to a millisecond before,
 * then a spin, as its timer ticks are coarse. */
static inline void vsh_sleep_until_ns(uint64_t deadline_ns) {
#ifdef _WIN32
    for (;;) {
        uint64_t now = vsh_now_ns();
        if (now >= deadline_ns) return;
        uint64_t left = deadline_ns - now;
        if (left > 2000000u) Sleep((DWORD)(left / 1000000u - 1u));
    }
#else
    struct timespec t;
    t.tv_sec = (time_t)(deadline_ns / 1000000000u);
    t.tv_nsec = (long)(deadline_ns % 1000000000u);
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &t, NULL) == EINTR) {
    }
#endif
}

/* ---------------------------------------------------------------- little-endian fields */
static inline void vsh_put16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static inline void vsh_put32(uint8_t *p, uint32_t v) {
    for (int i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i));
}
static inline void vsh_put64(uint8_t *p, uint64_t v) {
    for (int i = 0; i < 8; i++) p[i] = (uint8_t)(v >> (8 * i));
}
static inline void vsh_putf64(uint8_t *p, double d) {
    uint64_t v;
    memcpy(&v, &d, 8);
    vsh_put64(p, v);
}
static inline uint16_t vsh_get16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static inline uint32_t vsh_get32(const uint8_t *p) {
    uint32_t v = 0;
    for (int i = 3; i >= 0; i--) v = (v << 8) | p[i];
    return v;
}
static inline uint64_t vsh_get64(const uint8_t *p) {
    uint64_t v = 0;
    for (int i = 7; i >= 0; i--) v = (v << 8) | p[i];
    return v;
}
static inline double vsh_getf64(const uint8_t *p) {
    uint64_t v = vsh_get64(p);
    double d;
    memcpy(&d, &v, 8);
    return d;
}
static inline float vsh_getf32(const uint8_t *p) {
    uint32_t v = vsh_get32(p);
    float f;
    memcpy(&f, &v, 4);
    return f;
}

/* ---------------------------------------------------------------- pack / unpack */
/* A DEVICE datagram into out[VSH_DEVICE_BYTES]: position in m (model frame). */
static inline int vsh_pack_device(uint8_t out[VSH_DEVICE_BYTES], uint64_t sequence, uint64_t device_time_ns,
                                  const double position[3], uint32_t buttons, uint16_t flags) {
    for (int i = 0; i < 3; i++)
        if (!isfinite(position[i])) return VSH_NOT_FINITE;
    memcpy(out, "VSHP", 4);
    out[4] = VSH_VERSION;
    out[5] = VSH_DEVICE;
    vsh_put16(out + 6, flags);
    vsh_put64(out + 8, sequence);
    vsh_put64(out + 16, device_time_ns);
    for (int i = 0; i < 3; i++) vsh_putf64(out + 24 + 8 * i, position[i]);
    vsh_put32(out + 48, buttons);
    vsh_put32(out + 52, 0);
    return VSH_OK;
}

/* Check the common header of a bridge datagram of n bytes. */
static inline int vsh_check_header(const uint8_t *buf, size_t n) {
    if (n < 6 || memcmp(buf, "VSHP", 4) != 0) return VSH_BAD_MAGIC;
    if (buf[4] != VSH_VERSION) return VSH_BAD_VERSION;
    if (buf[5] != VSH_FORCE && buf[5] != VSH_ERROR) return VSH_BAD_TYPE;
    return VSH_OK;
}

/* A FORCE datagram of n bytes into *out. */
static inline int vsh_unpack_force(const uint8_t *buf, size_t n, vsh_reply *out) {
    int rc = vsh_check_header(buf, n);
    if (rc != VSH_OK) return rc;
    if (buf[5] != VSH_FORCE) return VSH_BAD_TYPE;
    if (n != VSH_FORCE_BYTES) return VSH_BAD_LENGTH;
    out->status = vsh_get16(buf + 6);
    out->sequence = vsh_get64(buf + 8);
    out->device_time_ns = vsh_get64(buf + 16);
    out->bridge_time_ns = vsh_get64(buf + 24);
    for (int i = 0; i < 3; i++) {
        out->force[i] = vsh_getf64(buf + 32 + 8 * i);
        if (!isfinite(out->force[i])) return VSH_NOT_FINITE;
    }
    out->loop_rate_hz = vsh_getf32(buf + 56);
    out->loop_steps = vsh_get32(buf + 60);
    return VSH_OK;
}

/* ---------------------------------------------------------------- sockets */
static inline void vsh_close(vsh_client *c) {
    if (c->fd != VSH_BAD_SOCKET) {
#ifdef _WIN32
        closesocket(c->fd);
        WSACleanup();
#else
        close(c->fd);
#endif
    }
    c->fd = VSH_BAD_SOCKET;
}

/* Open a client of the bridge at host:port; timeout_s bounds vsh_exchange. */
static inline int vsh_open(vsh_client *c, const char *host, uint16_t port, double timeout_s) {
    memset(c, 0, sizeof *c);
    c->fd = VSH_BAD_SOCKET;
    c->timeout_s = timeout_s > 0 ? timeout_s : 0.1;
#ifdef _WIN32
    WSADATA wsa;
    if (WSAStartup(MAKEWORD(2, 2), &wsa) != 0) return VSH_SOCKET;
#endif
    char service[8];
    snprintf(service, sizeof service, "%u", (unsigned)port);
    struct addrinfo hints, *res = NULL;
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_DGRAM;
    if (getaddrinfo(host, service, &hints, &res) != 0 || res == NULL) {
#ifdef _WIN32
        WSACleanup();
#endif
        return VSH_SOCKET;
    }
    c->fd = socket(res->ai_family, res->ai_socktype, res->ai_protocol);
    /* connect(): the system drops datagrams from anyone but the bridge */
    int ok = c->fd != VSH_BAD_SOCKET && connect(c->fd, res->ai_addr, (int)res->ai_addrlen) == 0;
    freeaddrinfo(res);
    if (!ok) {
        vsh_close(c);
        return VSH_SOCKET;
    }
#ifdef _WIN32
    u_long nonblocking = 1;
    ioctlsocket(c->fd, FIONBIO, &nonblocking);
#endif
    return VSH_OK;
}

/* Send this tick's position (m) without waiting. */
static inline int vsh_send(vsh_client *c, const double position[3], uint32_t buttons, uint16_t flags) {
    uint8_t buf[VSH_DEVICE_BYTES];
    int rc = vsh_pack_device(buf, c->sequence + 1, vsh_now_ns(), position, buttons, flags);
    if (rc != VSH_OK) return rc;
    c->sequence++;
#ifdef _WIN32
    if (send(c->fd, (const char *)buf, VSH_DEVICE_BYTES, 0) != VSH_DEVICE_BYTES) return VSH_SOCKET;
#else
    if (send(c->fd, buf, VSH_DEVICE_BYTES, 0) != VSH_DEVICE_BYTES) return VSH_SOCKET;
#endif
    return VSH_OK;
}

/* Read one datagram if one waits (timeout_s <= 0: do not wait). Keeps the
 * newest FORCE reply in c->last. Returns VSH_OK (a reply read), VSH_TIMEOUT
 * (nothing arrived), VSH_REFUSED (an ERROR reply), or another error. */
static inline int vsh_receive_one(vsh_client *c, double timeout_s) {
    uint8_t buf[256];
#ifdef _WIN32
    if (timeout_s > 0) {
        fd_set set;
        FD_ZERO(&set);
        FD_SET(c->fd, &set);
        struct timeval tv = {(long)timeout_s, (long)((timeout_s - (long)timeout_s) * 1e6)};
        if (select(0, &set, NULL, NULL, &tv) <= 0) return VSH_TIMEOUT;
    }
    int n = recv(c->fd, (char *)buf, sizeof buf, 0);
    if (n < 0) return WSAGetLastError() == WSAEWOULDBLOCK ? VSH_TIMEOUT : VSH_SOCKET;
#else
    if (timeout_s > 0) {
        struct pollfd p = {c->fd, POLLIN, 0};
        int ms = (int)ceil(timeout_s * 1e3);
        if (poll(&p, 1, ms) <= 0) return VSH_TIMEOUT;
    }
    ssize_t n = recv(c->fd, buf, sizeof buf, MSG_DONTWAIT);
    if (n < 0) return (errno == EAGAIN || errno == EWOULDBLOCK || errno == ECONNREFUSED) ? VSH_TIMEOUT : VSH_SOCKET;
#endif
    int rc = vsh_check_header(buf, (size_t)n);
    if (rc != VSH_OK) return rc;
    if (buf[5] == VSH_ERROR) {
        size_t len = n >= 18 ? vsh_get16(buf + 16) : 0;
        if (len > sizeof c->error - 1) len = sizeof c->error - 1;
        if (18 + len > (size_t)n) len = 0;
        c->error_code = vsh_get16(buf + 6);
        c->error_sequence = n >= 16 ? vsh_get64(buf + 8) : 0;
        memcpy(c->error, buf + 18, len);
        c->error[len] = '\0';
        return VSH_REFUSED;
    }
    vsh_reply r;
    rc = vsh_unpack_force(buf, (size_t)n, &r);
    if (rc != VSH_OK) return rc;
    if (c->last_ns == 0 || r.sequence > c->last.sequence) {
        c->last = r;
        c->last_ns = vsh_now_ns();
    }
    return VSH_OK;
}

/* Drain every reply that has arrived, without waiting; the number read. */
static inline int vsh_poll(vsh_client *c) {
    int count = 0;
    for (int i = 0; i < 64; i++) {
        int rc = vsh_receive_one(c, 0.0);
        if (rc == VSH_TIMEOUT || rc == VSH_SOCKET) break;
        count += rc == VSH_OK;
    }
    return count;
}

/* The newest force (N), or zero when no reply arrived in the last
 * watchdog_s seconds or the newest says the force is void: the device's
 * own watchdog (the bridge has one too). */
static inline void vsh_force_or_zero(const vsh_client *c, double watchdog_s, double force[3]) {
    int fresh = c->last_ns != 0 && (double)(vsh_now_ns() - c->last_ns) * 1e-9 <= watchdog_s;
    for (int i = 0; i < 3; i++) force[i] = fresh ? c->last.force[i] : 0.0;
}

/* Send the position (m) and wait for its reply: force (N) and, if reply is
 * not NULL, the whole reply. Replies to earlier datagrams are skipped. */
static inline int vsh_exchange(vsh_client *c, const double position[3], uint32_t buttons, double force[3],
                               vsh_reply *reply) {
    int rc = vsh_send(c, position, buttons, 0);
    if (rc != VSH_OK) return rc;
    uint64_t deadline = vsh_now_ns() + (uint64_t)(c->timeout_s * 1e9);
    for (;;) {
        uint64_t now = vsh_now_ns();
        if (now >= deadline) break;
        rc = vsh_receive_one(c, (double)(deadline - now) * 1e-9);
        if (rc == VSH_REFUSED && c->error_sequence == c->sequence) return rc;
        if (rc == VSH_OK && c->last.sequence == c->sequence) {
            for (int i = 0; i < 3; i++) force[i] = c->last.force[i];
            if (reply) *reply = c->last;
            return VSH_OK;
        }
    }
    for (int i = 0; i < 3; i++) force[i] = 0.0;
    return VSH_TIMEOUT;
}

/* Lift the tool (the device leaves or clutches). */
static inline int vsh_release(vsh_client *c) {
    const double origin[3] = {0.0, 0.0, 0.0};
    return vsh_send(c, origin, 0, VSH_FLAG_RELEASE);
}

#endif /* VOLSPRING_HAPTICS_H */
