/* sea-driver: the portable core on Linux, on the host-local bus (python-can udp_multicast datagrams)
 * or on SocketCAN (raw CAN FD socket). Options mirror `motor-driver` (bench/driver/cli.py).
 *
 * Host-local bus, exactly as bench/transport.py: an interface-local IPv6 group (ff11::/16 only) with
 * hop limit 0, so nothing leaves the host; python-can's msgpack datagram format; a datagram is taken
 * only if IPV6_PKTINFO says it was sent to the bus's group (unicast to the port is dropped); the
 * sender's own looped-back datagrams are dropped in send order (the SocketCAN contract). */
#define _GNU_SOURCE
#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <netinet/in.h>
#include <poll.h>
#include <sched.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <time.h>
#include <unistd.h>

#include "sea_hal.h"
#include "msgpack_can.h"

#define PORT_BASE 43200
#define PORT_SPAN 2000
#define ECHO_MAX 4096
#ifndef IPV6_MULTICAST_ALL
#define IPV6_MULTICAST_ALL 29
#endif

static int g_sock = -1;
static int g_udp = 1;
static struct sockaddr_in6 g_group;
static int g_verbose;
static volatile int g_stop;
static pid_t g_parent;

/* own echoes (host-local bus loops every datagram back to its sender) */
static struct { uint16_t id; uint8_t len; uint8_t data[8]; } g_echo[ECHO_MAX];
static unsigned g_echo_head, g_echo_n;

static void die(const char *msg)
{
    fprintf(stderr, "sea-driver: error: %s\n", msg);
    exit(2);
}

static void on_signal(int sig)
{
    (void)sig;
    g_stop = 1;
}

int64_t sea_hal_now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

static int64_t wall_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

uint16_t sea_hal_random_u16(void)
{
    uint16_t v = 0;
    FILE *f = fopen("/dev/urandom", "rb");
    if (f) {
        if (fread(&v, sizeof v, 1, f) != 1)
            v = 0;
        fclose(f);
    }
    if (v == 0)
        v = (uint16_t)(sea_hal_now_ns() ^ getpid());
    return v ? v : 1;
}

int sea_hal_can_send(const sea_frame_t *f)
{
    if (g_udp) {
        uint8_t buf[256];
        size_t n = sea_msgpack_pack_can(buf, sizeof buf, (double)wall_ns() * 1e-9, f->id, f->data, f->len);
        unsigned slot;
        if (n == 0)
            return -1;
        if (sendto(g_sock, buf, n, 0, (struct sockaddr *)&g_group, sizeof g_group) < 0)
            return -1;
        slot = (g_echo_head + g_echo_n) % ECHO_MAX;
        if (g_echo_n == ECHO_MAX) { /* full: drop the oldest, as a bounded deque */
            g_echo_head = (g_echo_head + 1) % ECHO_MAX;
            g_echo_n--;
        }
        g_echo[slot].id = f->id;
        g_echo[slot].len = f->len;
        memcpy(g_echo[slot].data, f->data, f->len);
        g_echo_n++;
        return 0;
    } else {
        struct can_frame cf;
        memset(&cf, 0, sizeof cf);
        cf.can_id = f->id;
        cf.can_dlc = f->len;
        memcpy(cf.data, f->data, f->len);
        return write(g_sock, &cf, sizeof cf) == (ssize_t)sizeof cf ? 0 : -1;
    }
}

static int own_echo(uint16_t id, const uint8_t *data, uint8_t len)
{
    if (g_echo_n && g_echo[g_echo_head].id == id && g_echo[g_echo_head].len == len
        && memcmp(g_echo[g_echo_head].data, data, len) == 0) {
        g_echo_head = (g_echo_head + 1) % ECHO_MAX;
        g_echo_n--;
        return 1;
    }
    return 0;
}

/* One queued datagram/frame: 1 delivered, 0 dropped, -1 nothing queued, -2 error. */
static int read_one(sea_frame_t *fr, int64_t *received)
{
    uint8_t buf[4096];
    uint8_t cbuf[256];
    struct iovec iov;
    struct msghdr mh;
    struct cmsghdr *cm;
    int64_t stamp = -1;
    ssize_t n;
    iov.iov_base = buf;
    iov.iov_len = sizeof buf;
    memset(&mh, 0, sizeof mh);
    mh.msg_iov = &iov;
    mh.msg_iovlen = 1;
    mh.msg_control = cbuf;
    mh.msg_controllen = sizeof cbuf;
    n = recvmsg(g_sock, &mh, MSG_DONTWAIT);
    if (n < 0)
        return (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) ? -1 : -2;
    for (cm = CMSG_FIRSTHDR(&mh); cm; cm = CMSG_NXTHDR(&mh, cm)) {
        if (cm->cmsg_level == SOL_SOCKET && cm->cmsg_type == SO_TIMESTAMPNS) {
            struct timespec ts;
            memcpy(&ts, CMSG_DATA(cm), sizeof ts);
            stamp = (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
        }
    }
    if (g_udp) {
        int to_group = 0;
        uint32_t id;
        const uint8_t *data;
        uint32_t len;
        int flags;
        for (cm = CMSG_FIRSTHDR(&mh); cm; cm = CMSG_NXTHDR(&mh, cm)) {
            if (cm->cmsg_level == IPPROTO_IPV6 && cm->cmsg_type == IPV6_PKTINFO) {
                struct in6_pktinfo pi;
                memcpy(&pi, CMSG_DATA(cm), sizeof pi);
                to_group = memcmp(&pi.ipi6_addr, &g_group.sin6_addr, 16) == 0;
            }
        }
        if (!to_group || (mh.msg_flags & (MSG_TRUNC | MSG_CTRUNC)))
            return 0; /* unicast to the port, another group, or no destination known */
        if (sea_msgpack_unpack_can(buf, (size_t)n, &id, &data, &len, &flags) != 0)
            return 0; /* not a python-can datagram */
        if (flags || id > 0x7FF || len > 8)
            return 0; /* extended, remote, error or FD frames: nothing for this node */
        if (own_echo((uint16_t)id, data, (uint8_t)len))
            return 0;
        fr->id = (uint16_t)id;
        fr->len = (uint8_t)len;
        memcpy(fr->data, data, len);
    } else {
        struct canfd_frame cf;
        if ((size_t)n < CAN_MTU)
            return 0;
        memcpy(&cf, buf, sizeof cf < (size_t)n ? sizeof cf : (size_t)n);
        if (cf.can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG) || cf.len > 8)
            return 0;
        fr->id = (uint16_t)(cf.can_id & CAN_SFF_MASK);
        fr->len = cf.len;
        memcpy(fr->data, cf.data, cf.len);
    }
    {
        /* the receive instant on the monotonic clock: the wall stamp only measures the queueing age */
        const int64_t mono = sea_hal_now_ns(), wall = wall_ns();
        int64_t age = stamp >= 0 ? wall - stamp : 0;
        *received = mono - (age > 0 ? age : 0);
    }
    return 1;
}

int sea_hal_can_recv(sea_frame_t *fr, int64_t *received, int64_t timeout_ns)
{
    const int64_t deadline = sea_hal_now_ns() + timeout_ns;
    for (;;) {
        int rc, ms;
        struct pollfd p;
        while ((rc = read_one(fr, received)) == 0) {
        }
        if (rc == 1)
            return 1;
        if (rc == -2)
            return g_stop ? 0 : -1;
        if (g_stop)
            return 0;
        if (g_parent > 1 && getppid() != g_parent) {
            g_stop = 1;
            return 0;
        }
        {
            int64_t left = deadline - sea_hal_now_ns();
            struct timespec ts;
            if (left <= 0)
                return 0;
            p.fd = g_sock;
            p.events = POLLIN;
            ts.tv_sec = (time_t)(left / 1000000000);
            ts.tv_nsec = (long)(left % 1000000000);
            ms = ppoll(&p, 1, &ts, NULL);
            if (ms < 0 && errno != EINTR)
                return -1;
        }
    }
}

static int port_from_group(const struct in6_addr *a)
{
    unsigned r = 0;
    int i;
    for (i = 0; i < 16; i++)
        r = (r * 256u + a->s6_addr[i]) % PORT_SPAN;
    return PORT_BASE + (int)r;
}

static void open_udp(const char *channel, int port)
{
    int one = 1, zero = 0, hops = 0, size = 8 * 1024 * 1024;
    struct ipv6_mreq mreq;
    struct sockaddr_in6 bind_addr;
    char group[INET6_ADDRSTRLEN + 1];
    char msg[256];
    const char *pct = strchr(channel, '%');
    size_t glen = pct ? (size_t)(pct - channel) : strlen(channel);
    if (glen >= sizeof group)
        die("channel is not an IPv6 multicast group");
    memcpy(group, channel, glen);
    group[glen] = 0;
    memset(&g_group, 0, sizeof g_group);
    g_group.sin6_family = AF_INET6;
    if (inet_pton(AF_INET6, group, &g_group.sin6_addr) != 1) {
        snprintf(msg, sizeof msg, "'%s' is not an IPv6 multicast group (--channel)", channel);
        die(msg);
    }
    if (!(g_group.sin6_addr.s6_addr[0] == 0xff && g_group.sin6_addr.s6_addr[1] == 0x11)) {
        snprintf(msg, sizeof msg, "%s is outside ff11::/16: the host-local bus only uses interface-local "
                 "groups (hop_limit=0), so its traffic never leaves this host (--channel)", channel);
        die(msg);
    }
    if (port == 0)
        port = port_from_group(&g_group.sin6_addr);
    if (port < 1024 || port > 65535)
        die("port out of range 1024..65535 (--port)");
    g_group.sin6_port = htons((uint16_t)port);
    g_sock = socket(AF_INET6, SOCK_DGRAM, 0);
    if (g_sock < 0)
        die("cannot open an IPv6 UDP socket");
    if (setsockopt(g_sock, IPPROTO_IPV6, IPV6_MULTICAST_HOPS, &hops, sizeof hops) != 0)
        die("cannot set the multicast hop limit to 0");
    setsockopt(g_sock, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    setsockopt(g_sock, SOL_SOCKET, SO_REUSEPORT, &one, sizeof one);
    setsockopt(g_sock, SOL_SOCKET, SO_TIMESTAMPNS, &one, sizeof one);
    memset(&bind_addr, 0, sizeof bind_addr);
    bind_addr.sin6_family = AF_INET6;
    bind_addr.sin6_addr = in6addr_any;
    bind_addr.sin6_port = htons((uint16_t)port);
    if (bind(g_sock, (struct sockaddr *)&bind_addr, sizeof bind_addr) != 0) {
        snprintf(msg, sizeof msg, "cannot bind port %d: %s", port, strerror(errno));
        die(msg);
    }
    memcpy(&mreq.ipv6mr_multiaddr, &g_group.sin6_addr, 16);
    mreq.ipv6mr_interface = 0;
    if (setsockopt(g_sock, IPPROTO_IPV6, IPV6_JOIN_GROUP, &mreq, sizeof mreq) != 0) {
        snprintf(msg, sizeof msg, "cannot join %s: %s", channel, strerror(errno));
        die(msg);
    }
    if (setsockopt(g_sock, SOL_SOCKET, SO_RCVBUFFORCE, &size, sizeof size) != 0)
        setsockopt(g_sock, SOL_SOCKET, SO_RCVBUF, &size, sizeof size);
    setsockopt(g_sock, IPPROTO_IPV6, IPV6_MULTICAST_ALL, &zero, sizeof zero);
    if (setsockopt(g_sock, IPPROTO_IPV6, IPV6_RECVPKTINFO, &one, sizeof one) != 0)
        die("cannot filter the host-local bus by destination group (IPV6_RECVPKTINFO)");
    if (g_verbose)
        fprintf(stderr, "sea-driver: udp_multicast:%s port %d\n", channel, port);
}

static void open_socketcan(const char *channel)
{
    struct sockaddr_can addr;
    int one = 1;
    char msg[256];
    unsigned idx = if_nametoindex(channel);
    if (idx == 0) {
        snprintf(msg, sizeof msg, "no CAN interface %s (e.g. vcan0: ip link add dev vcan0 type vcan)", channel);
        die(msg);
    }
    g_sock = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (g_sock < 0)
        die("cannot open a raw CAN socket");
    setsockopt(g_sock, SOL_CAN_RAW, CAN_RAW_FD_FRAMES, &one, sizeof one);
    setsockopt(g_sock, SOL_SOCKET, SO_TIMESTAMPNS, &one, sizeof one);
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = (int)idx;
    if (bind(g_sock, (struct sockaddr *)&addr, sizeof addr) != 0) {
        snprintf(msg, sizeof msg, "cannot bind to %s: %s", channel, strerror(errno));
        die(msg);
    }
    if (g_verbose)
        fprintf(stderr, "sea-driver: socketcan:%s\n", channel);
}

static void log_event(void *ctx, int64_t now_ns, const char *kind, int32_t a, int32_t b)
{
    (void)ctx;
    if (g_verbose)
        fprintf(stderr, "sea-driver: t=%.4f s %s %d %d\n", (double)now_ns * 1e-9, kind, (int)a, (int)b);
}

static long parse_long(const char *opt, const char *v, long lo, long hi)
{
    char *end;
    char msg[160];
    long x;
    errno = 0;
    x = strtol(v, &end, 0);
    if (errno || *end || x < lo || x > hi) {
        snprintf(msg, sizeof msg, "%s %s out of range %ld..%ld", opt, v, lo, hi);
        die(msg);
    }
    return x;
}

static void usage(void)
{
    fputs("usage: sea-driver [-i udp_multicast|socketcan] [-c CHANNEL] [--port N] [--node-id 1..13]\n"
          "                  [--rate-hz HZ] [--first-session 1..65535] [--parent-pid PID] [--spin]\n"
          "                  [--cpu N] [-v]\n"
          "The RES-CLF QP reference motor driver (C99 core, firmware/) on the host-local bus or SocketCAN.\n",
          stderr);
}

int main(int argc, char **argv)
{
    const char *iface = "udp_multicast", *channel = NULL;
    int port = 0, spin = 0, cpu = -1, i;
    long node = 1, first_session = -1;
    double rate = 5000.0;
    sea_config_t cfg;
    static sea_driver_t drv;
    struct sigaction sa;
    char msg[200];
    const char *env;
    for (i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
#define NEED_VALUE() do { if (!v) { snprintf(msg, sizeof msg, "%s needs a value", a); die(msg); } i++; } while (0)
        if (!strcmp(a, "-h") || !strcmp(a, "--help")) {
            usage();
            return 0;
        } else if (!strcmp(a, "-i") || !strcmp(a, "--interface")) {
            NEED_VALUE();
            iface = v;
        } else if (!strcmp(a, "-c") || !strcmp(a, "--channel")) {
            NEED_VALUE();
            channel = v;
        } else if (!strcmp(a, "--port")) {
            NEED_VALUE();
            port = (int)parse_long(a, v, 1024, 65535);
        } else if (!strcmp(a, "--node-id")) {
            NEED_VALUE();
            node = parse_long(a, v, 1, 13);
        } else if (!strcmp(a, "--rate-hz")) {
            char *end;
            NEED_VALUE();
            rate = strtod(v, &end);
            if (*end || !(rate > 0.0 && rate <= 20000.0)) {
                snprintf(msg, sizeof msg, "rate %s Hz out of range (0, 20000] (--rate-hz)", v);
                die(msg);
            }
        } else if (!strcmp(a, "--first-session")) {
            NEED_VALUE();
            first_session = parse_long(a, v, 1, 65535);
        } else if (!strcmp(a, "--parent-pid")) {
            NEED_VALUE();
            g_parent = (pid_t)parse_long(a, v, 1, 0x7FFFFFFF);
        } else if (!strcmp(a, "--cpu")) {
            NEED_VALUE();
            cpu = (int)parse_long(a, v, 0, 1023);
        } else if (!strcmp(a, "--bitrate") || !strcmp(a, "--data-bitrate")) {
            NEED_VALUE(); /* set on the interface (ip link), not by a node */
        } else if (!strcmp(a, "--fd")) {
            /* the SocketCAN socket always accepts FD frames; the node sends classic frames */
        } else if (!strcmp(a, "--spin")) {
            spin = 1;
        } else if (!strcmp(a, "-v") || !strcmp(a, "--verbose")) {
            g_verbose = 1;
        } else if (!strcmp(a, "--faults") || !strcmp(a, "--fault-log")) {
            die("fault injection on the driver's send path (--faults) is a feature of the Python "
                "motor-driver, not of sea-driver");
        } else {
            snprintf(msg, sizeof msg, "unknown option %s (see --help)", a);
            die(msg);
        }
    }
    if (!channel && (env = getenv("CAN_CHANNEL")) != NULL)
        channel = env;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    if (g_parent > 1) {
        prctl(PR_SET_PDEATHSIG, SIGTERM);
        if (getppid() != g_parent)
            return 0; /* the parent is already gone */
    }
    if (cpu >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(cpu, &set);
        sched_setaffinity(0, sizeof set, &set);
    }
    if (spin)
        setpriority(PRIO_PROCESS, 0, 5); /* a busy-polling loop yields to anything else that wakes up */
    if (!strcmp(iface, "udp_multicast")) {
        if (!channel)
            die("the host-local bus needs its group (-c ff11::...; `bench run` passes it)");
        open_udp(channel, port);
        g_udp = 1;
    } else if (!strcmp(iface, "socketcan")) {
        if (!channel)
            die("interface 'socketcan' needs a channel (-c/--channel, e.g. vcan0)");
        open_socketcan(channel);
        g_udp = 0;
    } else {
        snprintf(msg, sizeof msg, "interface %s not supported by sea-driver (udp_multicast or socketcan)", iface);
        die(msg);
    }
    sea_config_default(&cfg);
    cfg.node_id = (uint8_t)node;
    cfg.control_rate_hz = rate;
    cfg.first_session = first_session > 0 ? (uint16_t)first_session : sea_hal_random_u16();
    if (sea_driver_init(&drv, &cfg) != 0)
        die("invalid driver configuration");
    drv.on_event = log_event;
    if (g_verbose)
        fprintf(stderr, "sea-driver: node %ld, %g Hz\n", node, rate);
    if (sea_app_run(&drv, &g_stop, 1000000, spin) != 0) {
        snprintf(msg, sizeof msg, "bus error: %s", strerror(errno));
        die(msg);
    }
    if (g_verbose) {
        fprintf(stderr, "sea-driver: stopped; %u commands, %u frames rejected\n", (unsigned)drv.commands,
                (unsigned)sea_driver_rejected(&drv));
        fprintf(stderr, "sea-driver: encoder rx crc/rep/seq/stale %u/%u/%u/%u, setpoint rx %u/%u/%u/%u, bad seq %u, "
                "control %u, param %u, invalid setpoints %u, late cycles %u\n",
                (unsigned)drv.rx_enc.counts[1], (unsigned)drv.rx_enc.counts[2], (unsigned)drv.rx_enc.counts[3],
                (unsigned)drv.rx_enc.counts[4], (unsigned)drv.rx_sp.counts[1], (unsigned)drv.rx_sp.counts[2],
                (unsigned)drv.rx_sp.counts[3], (unsigned)drv.rx_sp.counts[4], (unsigned)drv.bad_sequence,
                (unsigned)drv.control_rejected, (unsigned)drv.param_rejected, (unsigned)drv.invalid_setpoints,
                (unsigned)drv.late_cycles);
    }
    close(g_sock);
    return 0;
}
