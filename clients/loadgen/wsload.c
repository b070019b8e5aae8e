/* wsload: a WebSocket load generator for `WS /v1/robots/{robot}/stream` that is not the bottleneck.
 *
 * N sessions, each sending one JSON sample per tick of one timerfd (CLOCK_MONOTONIC, period 1/rate), all
 * sockets and the timer in one epoll loop, one thread. The WebSocket framing (RFC 6455: the upgrade request,
 * masked client frames, unmasked server frames up to 64-bit lengths) is written here: no library.
 *
 * It reports its own lateness beside the server's round trips: how late each tick was handled after the time
 * it was due (and the ticks the timer counted as missed), and its own CPU time per sample, so that a slow
 * result can be told from a slow generator.
 *
 *   wsload HOST PORT ROBOT SESSIONS RATE_HZ SECONDS SAMPLE_JSON [DEADLINE_S [VERSION]]
 *
 * SAMPLE_JSON is the sample's channels without seq, e.g. '"q":[0.3,0.6],"tau":[1.0,2.0]'. DEADLINE_S < 0
 * leaves the hello without deadline_s (the service's default); VERSION pins a model version ("-": the active
 * one). WSLOAD_PATH overrides the URL path (another endpoint of the same protocol). Prints one JSON line.
 * Error frames count in the round trips too: a SAMPLE_JSON the service refuses times the transport and the
 * checks alone (no estimate).
 */
#define _GNU_SOURCE
#include <arpa/inet.h>
#include <errno.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/epoll.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/timerfd.h>
#include <time.h>
#include <unistd.h>

#define RING 65536 /* send times kept per session, by seq */
#define RBUF (1 << 20)

typedef struct {
    int fd;
    uint64_t seq;
    double *t_sent;
    unsigned char *buf;
    size_t len;
    int open;
} session_t;

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void die(const char *what) {
    fprintf(stderr, "wsload: %s: %s\n", what, strerror(errno));
    exit(2);
}

static int cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double pct(double *v, size_t n, double p) {
    if (n == 0) return -1.0;
    size_t i = (size_t)(p / 100.0 * (double)(n - 1) + 0.5);
    return v[i < n ? i : n - 1];
}

/* One masked text frame (clients must mask; a zero key keeps the payload readable and costs no XOR). */
static int send_text(int fd, const char *text, size_t n) {
    unsigned char hdr[14];
    size_t h = 0;
    hdr[h++] = 0x81;
    if (n < 126) {
        hdr[h++] = 0x80 | (unsigned char)n;
    } else if (n < 65536) {
        hdr[h++] = 0x80 | 126;
        hdr[h++] = (unsigned char)(n >> 8);
        hdr[h++] = (unsigned char)n;
    } else {
        hdr[h++] = 0x80 | 127;
        for (int i = 7; i >= 0; i--) hdr[h++] = (unsigned char)((uint64_t)n >> (8 * i));
    }
    memset(hdr + h, 0, 4);
    h += 4;
    struct iovec iov[2] = {{hdr, h}, {(void *)text, n}};
    struct msghdr msg = {0};
    msg.msg_iov = iov;
    msg.msg_iovlen = 2;
    ssize_t w = sendmsg(fd, &msg, MSG_NOSIGNAL);
    return w == (ssize_t)(h + n) ? 0 : -1;
}

static int connect_ws(const char *host, const char *port, const char *robot) {
    const char *path_env = getenv("WSLOAD_PATH");
    char path[256];
    if (path_env) snprintf(path, sizeof path, "%s", path_env);
    else snprintf(path, sizeof path, "/v1/robots/%s/stream", robot);
    struct addrinfo hints = {0}, *res;
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    if (getaddrinfo(host, port, &hints, &res) != 0) die("getaddrinfo");
    int fd = socket(res->ai_family, SOCK_STREAM, 0);
    if (fd < 0) die("socket");
    if (connect(fd, res->ai_addr, res->ai_addrlen) < 0) die("connect");
    freeaddrinfo(res);
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    char req[512];
    int n = snprintf(req, sizeof req,
                     "GET %s HTTP/1.1\r\nHost: %s:%s\r\nUpgrade: websocket\r\n"
                     "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                     "Sec-WebSocket-Version: 13\r\n\r\n",
                     path, host, port);
    if (write(fd, req, (size_t)n) != n) die("upgrade request");
    char resp[4096];
    size_t got = 0;
    while (got < sizeof resp - 1) { /* read the response head, byte by byte: frames may follow it */
        ssize_t r = read(fd, resp + got, 1);
        if (r <= 0) die("upgrade response");
        got++;
        if (got >= 4 && memcmp(resp + got - 4, "\r\n\r\n", 4) == 0) break;
    }
    resp[got] = 0;
    if (strncmp(resp, "HTTP/1.1 101", 12) != 0) {
        fprintf(stderr, "wsload: the service refused the WebSocket upgrade: %.80s\n", resp);
        exit(2);
    }
    return fd;
}

/* Next complete server frame in s->buf: its payload (NUL-terminated in place) or NULL. */
static char *next_frame(session_t *s, size_t *used, size_t *plen, int *opcode) {
    unsigned char *b = s->buf;
    if (s->len < 2) return NULL;
    uint64_t n = b[1] & 0x7f;
    size_t h = 2;
    if (n == 126) {
        if (s->len < 4) return NULL;
        n = ((uint64_t)b[2] << 8) | b[3];
        h = 4;
    } else if (n == 127) {
        if (s->len < 10) return NULL;
        n = 0;
        for (int i = 0; i < 8; i++) n = (n << 8) | b[2 + i];
        h = 10;
    }
    if (h + n + 1 > RBUF) {
        fprintf(stderr, "wsload: a frame of %llu bytes is larger than the buffer\n", (unsigned long long)n);
        exit(2);
    }
    if (s->len < h + n) return NULL;
    *opcode = b[0] & 0x0f;
    *used = h + n;
    *plen = n;
    return (char *)b + h;
}

int main(int argc, char **argv) {
    if (argc < 8) {
        fprintf(stderr, "usage: wsload HOST PORT ROBOT SESSIONS RATE_HZ SECONDS SAMPLE_JSON [DEADLINE_S [VERSION]]\n");
        return 2;
    }
    const char *host = argv[1], *port = argv[2], *robot = argv[3], *sample = argv[7];
    int n_sessions = atoi(argv[4]);
    double rate = atof(argv[5]), seconds = atof(argv[6]);
    double deadline = argc > 8 ? atof(argv[8]) : -1.0;
    const char *version = argc > 9 && strcmp(argv[9], "-") != 0 ? argv[9] : NULL;
    if (n_sessions < 1 || rate <= 0 || seconds <= 0) {
        fprintf(stderr, "wsload: SESSIONS >= 1, RATE_HZ > 0 and SECONDS > 0 are needed\n");
        return 2;
    }
    size_t max_samples = (size_t)(rate * seconds * n_sessions) + 16;
    double *age = malloc(max_samples * sizeof *age);
    size_t n_age = 0;
    double *rtt = malloc(max_samples * sizeof *rtt), *late = malloc((size_t)(rate * seconds + 16) * sizeof *late);
    session_t *ss = calloc((size_t)n_sessions, sizeof *ss);
    if (!rtt || !late || !ss) die("malloc");
    int ep = epoll_create1(0);
    char hello[256];
    char extra[160] = "";
    if (deadline >= 0) snprintf(extra, sizeof extra, ",\"deadline_s\":%g", deadline);
    if (version) snprintf(extra + strlen(extra), sizeof extra - strlen(extra), ",\"version\":\"%s\"", version);
    int hn = snprintf(hello, sizeof hello, "{\"type\":\"hello\",\"rate_hz\":%g%s}", rate, extra);
    for (int i = 0; i < n_sessions; i++) {
        session_t *s = &ss[i];
        s->fd = connect_ws(host, port, robot);
        s->t_sent = calloc(RING, sizeof(double));
        s->buf = malloc(RBUF);
        if (!s->t_sent || !s->buf) die("malloc");
        if (send_text(s->fd, hello, (size_t)hn) < 0) die("hello");
        struct epoll_event ev = {.events = EPOLLIN, .data.u32 = (uint32_t)i};
        if (epoll_ctl(ep, EPOLL_CTL_ADD, s->fd, &ev) < 0) die("epoll_ctl");
    }
    int tfd = timerfd_create(CLOCK_MONOTONIC, 0);
    long period_ns = (long)(1e9 / rate);
    struct itimerspec its = {{period_ns / 1000000000L, period_ns % 1000000000L},
                             {period_ns / 1000000000L, period_ns % 1000000000L}};
    if (timerfd_settime(tfd, 0, &its, NULL) < 0) die("timerfd_settime");
    struct epoll_event tev = {.events = EPOLLIN, .data.u32 = 0xffffffffu};
    epoll_ctl(ep, EPOLL_CTL_ADD, tfd, &tev);

    size_t n_rtt = 0, n_late = 0;
    uint64_t answers = 0, skipped_frames = 0, skipped_total = 0, errors = 0, missed_ticks = 0, sent = 0;
    int opened = 0;
    double t_first_tick = -1, t_end = 0, due = 0;
    char msg[8192];
    struct rusage ru0, ru1;
    getrusage(RUSAGE_SELF, &ru0);
    struct epoll_event evs[64];
    for (;;) {
        int ne = epoll_wait(ep, evs, 64, 1000);
        if (ne < 0 && errno != EINTR) die("epoll_wait");
        double t = now_s();
        if (t_first_tick > 0 && t > t_end + 1.0) break; /* one second to collect the last answers */
        for (int k = 0; k < ne; k++) {
            uint32_t id = evs[k].data.u32;
            if (id == 0xffffffffu) {
                uint64_t exp;
                if (read(tfd, &exp, sizeof exp) != sizeof exp) continue;
                if (opened < n_sessions) continue; /* ticks before every session is open do not count */
                if (t_first_tick < 0) {
                    t_first_tick = t;
                    t_end = t + seconds;
                    due = t;
                } else {
                    due += (double)exp / rate;
                }
                if (exp > 1) missed_ticks += exp - 1;
                if (t > t_end) continue;
                late[n_late++] = t - due;
                for (int i = 0; i < n_sessions; i++) {
                    session_t *s = &ss[i];
                    if (!s->open) continue;
                    uint64_t seq = ++s->seq;
                    int n = snprintf(msg, sizeof msg, "{\"seq\":%llu,%s}", (unsigned long long)seq, sample);
                    s->t_sent[seq % RING] = now_s();
                    if (send_text(s->fd, msg, (size_t)n) < 0) die("send");
                    sent++;
                }
                continue;
            }
            session_t *s = &ss[id];
            ssize_t r = read(s->fd, s->buf + s->len, RBUF - 1 - s->len);
            if (r <= 0) {
                fprintf(stderr, "wsload: session %u closed by the service\n", id);
                epoll_ctl(ep, EPOLL_CTL_DEL, s->fd, NULL);
                if (!s->open) opened++;
                s->open = 0;
                continue;
            }
            s->len += (size_t)r;
            size_t used, plen;
            int op;
            char *p;
            while ((p = next_frame(s, &used, &plen, &op)) != NULL) {
                double t_rx = now_s();
                char save = p[plen];
                p[plen] = 0;
                if (op == 1) {
                    if (!s->open) {
                        if (strstr(p, "\"type\":\"session\"") == NULL) {
                            fprintf(stderr, "wsload: the hello was refused: %.200s\n", p);
                            exit(2);
                        }
                        s->open = 1;
                        opened++;
                    } else {
                        char *q = strstr(p, "\"seq\":");
                        long long seq = q ? atoll(q + 6) : -1;
                        if (strncmp(p, "{\"type\":\"answer\"", 16) == 0) {
                            answers++;
                            char *sk = strstr(p, "\"skipped\":");
                            if (sk) skipped_total += (uint64_t)atoll(sk + 10);
                            char *ag = strstr(p, "\"age_us\":");
                            if (ag && n_age < max_samples) age[n_age++] = atof(ag + 9);
                            if (seq > 0 && n_rtt < max_samples) rtt[n_rtt++] = t_rx - s->t_sent[seq % RING];
                        } else if (strncmp(p, "{\"type\":\"skipped\"", 17) == 0) {
                            skipped_frames++;
                            char *c = strstr(p, "\"count\":");
                            if (c) skipped_total += (uint64_t)atoll(c + 8);
                        } else if (strncmp(p, "{\"type\":\"error\"", 15) == 0) {
                            errors++;
                            if (seq > 0 && n_rtt < max_samples) rtt[n_rtt++] = t_rx - s->t_sent[seq % RING];
                        }
                    }
                }
                p[plen] = save;
                memmove(s->buf, s->buf + used, s->len - used);
                s->len -= used;
            }
        }
    }
    getrusage(RUSAGE_SELF, &ru1);
    double cpu = (ru1.ru_utime.tv_sec - ru0.ru_utime.tv_sec) + (ru1.ru_utime.tv_usec - ru0.ru_utime.tv_usec) * 1e-6 +
                 (ru1.ru_stime.tv_sec - ru0.ru_stime.tv_sec) + (ru1.ru_stime.tv_usec - ru0.ru_stime.tv_usec) * 1e-6;
    uint64_t over_period = 0;
    for (size_t i = 0; i < n_rtt; i++) over_period += rtt[i] > 1.0 / rate;
    qsort(rtt, n_rtt, sizeof *rtt, cmp_double);
    qsort(late, n_late, sizeof *late, cmp_double);
    qsort(age, n_age, sizeof *age, cmp_double);
    printf("{\"sessions\":%d,\"rate_hz\":%g,\"seconds\":%g,\"sent\":%llu,\"answers\":%llu,\"skipped\":%llu,"
           "\"skipped_frames\":%llu,\"errors\":%llu,\"missing\":%lld,"
           "\"rtt_p50_us\":%.1f,\"rtt_p99_us\":%.1f,\"rtt_max_us\":%.1f,"
           "\"own_late_p50_us\":%.1f,\"own_late_p99_us\":%.1f,\"own_late_max_us\":%.1f,\"own_missed_ticks\":%llu,"
           "\"own_cpu_us_per_sample\":%.2f,\"over_period\":%llu,\"age_p99_us\":%.1f,\"age_max_us\":%.1f}\n",
           n_sessions, rate, seconds, (unsigned long long)sent, (unsigned long long)answers,
           (unsigned long long)skipped_total, (unsigned long long)skipped_frames, (unsigned long long)errors,
           (long long)sent - (long long)answers - (long long)skipped_total - (long long)errors,
           pct(rtt, n_rtt, 50) * 1e6, pct(rtt, n_rtt, 99) * 1e6, n_rtt ? rtt[n_rtt - 1] * 1e6 : -1.0,
           pct(late, n_late, 50) * 1e6, pct(late, n_late, 99) * 1e6, n_late ? late[n_late - 1] * 1e6 : -1.0,
           (unsigned long long)missed_ticks, sent ? cpu / (double)sent * 1e6 : -1.0, (unsigned long long)over_period, pct(age, n_age, 99), n_age ? age[n_age - 1] : -1.0);
    return 0;
}
