/* The router's compiled data plane: the vehicle link's pass-through telemetry served without a Python call, and
 * the GCS links' frames with one Python call (Router._run_hooks) for a frame a guard or an observer must see.
 *
 * The pure-Python router (gateway/mavlink/router.py with links/udp.py and frames.py) is the reference and
 * the fallback: this file does, for the datagrams it serves, exactly what that path does, and hands every
 * other datagram to it, in order (tests/test_dataplane_differential.py compares the two). The glue, the
 * selection and the rules of what is served are in gateway/mavlink/dataplane.py.
 *
 * Plane(vehicle_fd, stamped, table): one plane per router. `table` is a bytes object of 65536 * 4 bytes, one
 * record per message id below 65536 (ids above are never served):
 *   [0] 1 if the dialect knows the id (its CRC can be checked), else 0;
 *   [1] CRC_EXTRA (gateway.mavlink.frames.MESSAGES, read from the dialect in gateway.mavlink.messages);
 *   [2] action: 0 forward only, 1 forward and keep in latest-frame slot number [3], 2 hand to Python
 *       (an observer must see it);
 *   [3] byte offset of target_system in the payload + 1 (0: the message has none), or the slot number for
 *       action 1 (slot messages have no target_system: dataplane.py checks).
 *
 * Plane.set_table(table): the records again (an observer added while the router runs).
 * Plane.set_vehicle_peer(addr, any_source, sysids): the vehicle link's one peer, as (family, packed address
 *   bytes, port, flowinfo, scope_id) or None (no peer: nothing is served); any_source: datagrams from any
 *   address are that peer's (udpout); sysids: 32 bytes, bit s set when the peer has shown system s.
 * Plane.set_dests(dests): the GCS links, [(fd, counters, [addr, ...])]: every frame served goes to every
 *   address of every link, one datagram per frame, as UdpLink.send does; counters: the link's LinkCounters.
 * Plane.set_slots(slots): [LatestFrame]; their sysid/compid and trip (the quiet box: None or (z_min, vz_min,
 *   lag_min, lag_max), router.trip_out) are read at each run() and after each Python call; a datagram with a
 *   slot frame outside its slot's box is handed to the Python path (which keeps it and calls on_trip).
 * Plane.set_sinks(record_batches): the sinks' record_batch methods, each called per served datagram with
 *   ([(frame,), ...], time.time()) as the Python pump calls it (a call that raises is counted, not fatal).
 * Plane.run(timeout_s, extra_fds, serve, wall_offset, drained_t, vcounters): one epoll set (the vehicle socket
 *   and extra_fds, registered again only when the list changes), a wait rounded up to the ms as the Python
 *   loop's select.epoll rounds it;
 *   -> (ready extra fds, handed-over datagrams [(data, addr tuple, kernel wall stamp or None)] or None, served,
 *       arrival_t, drained_t, last read time or None, sink errors, holding)
 *   Waits up to timeout_s (s) for the vehicle socket or any of extra_fds; serves the vehicle's datagrams
 *   (when `serve`) until an extra fd is ready, the time is up or a datagram needs Python: that one is handed
 *   over, and the rest of its read is kept (`holding` true) and served first by the next run() that may serve,
 *   after Python routed the handed one (and changed the peers, the table or the slots' sources as that
 *   datagram made it: the next run() reads them again), so every datagram is routed in the order it came.
 *   Served frames update the slots (frame, t, count: after each read, before its frames are sent), and the
 *   vehicle counters (bytes_in, frames_in, unstamped) and the destinations' (frames_out, bytes_out, dropped,
 *   no_peer) before it returns. served: frames served. arrival_t, drained_t: monotonic s, as UdpLink keeps
 *   them. If the vehicle socket is ready but not served (serve false, or an error to read), its fd is among
 *   the ready ones. With no vehicle peer, datagrams kept are handed over.
 * Plane.release(): the datagrams kept, handed over (or None): the router stops running the plane.
 *
 * The GCS side (dataplane.py says what is served and what goes to Python):
 * Plane.set_dests(dests) with, per GCS link, also [peer sysids (32 bytes), ...], the link's sysids and [Peer, ...].
 * Plane.set_vehicle_dest((fd, counters, [addr, ...], [sysids, ...], link sysids)): the vehicle as a destination.
 * Plane.set_gcs([(link, splitter, multi, any_source, enabled), ...]): the GCS links the plane may serve.
 * Plane.set_down(table, hooks_down, run_hooks, route_down, record_down or None, router): the GCS frames' records
 *   (known, crc_extra, action 0 forward / 1 hooks / 2 Python, target_system offset + 1) and what the plane calls.
 * Plane.set_watch([(object, attribute, value), ...]): the versions its tables were made from; a hook call that
 *   changes one ends the run (the rest of that read kept for the next).
 * Plane.run(..., gserve): also serves the GCS links of bitmask gserve; its result has a ninth element: None or
 *   [(GCS link number, handed-over datagrams or None, holding)] for the links whose state changed.
 * Plane.release_gcs() -> [(GCS link number, [datagram, ...])]; Plane.gcs_served() -> GCS frames served.
 * Plane.run(..., gserve, on_due): with on_due (callable or None), the time being up with nothing for Python (no fd
 *   ready, nothing handed over or kept, no GCS link's state changed) does not end the run: the counters are
 *   added as at the end of a run, then on_due((served, arrival_t, drained_t, last read time or None, sink
 *   errors, holding)) is called with what the run served so far (the run's result then counts from zero),
 *   and returns None (the run ends, as it would have) or (timeout_s, wall_offset): the run goes on waiting
 *   that long, with that wall offset and the slots' sources read again. The router's timers run there
 *   (Router.run's `_on_due`) without the run's return and the next run's setup.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#if defined(__linux__)
#include <errno.h>
#include <math.h>
#include <unistd.h>
#include <sys/epoll.h>
#include <stdint.h>
#include <string.h>
#include <time.h>
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>

#define READ_BATCH 64              /* datagrams per recvmmsg: links/base.py READ_BATCH */
#define DGRAM_MAX 65536            /* bytes per datagram read: UdpLink reads recv(65536) */
#define SEND_BATCH 256             /* frames queued per destination before a sendmmsg */
#define MAX_SLOTS 16
#define MAX_EXTRA 63               /* extra fds per run() */
#define CLOCK_STEP_S 0.002         /* links/udp.py _CLOCK_STEP_S */
#define MAX_FRAMES_DGRAM (DGRAM_MAX / 8 + 1)
#define FRAME_MAX 280              /* a MAVLink 2 frame: 10 + 255 + 2 + 13 (signature) bytes */

typedef struct {
    struct sockaddr_storage ss;
    socklen_t len;
} Addr;

typedef struct {
    int fd;
    PyObject *counters;            /* the link's LinkCounters */
    Py_ssize_t npeers;
    Addr *peers;
    long long frames_out, bytes_out, dropped, no_peer;   /* deltas since the last flush */
    unsigned nq;                                         /* frames queued */
    struct mmsghdr q[SEND_BATCH];
    struct iovec qiov[SEND_BATCH];
    /* for the GCS side (set_dests with the optional fields, set_vehicle_dest): the peers' system ids (32-byte
     * bitsets, one per peer), the link's (link.sysids), and the Peer objects (GCS links: current_peer, last_rx) */
    unsigned char (*psys)[32];
    unsigned char lsys[32];
    PyObject **pobjs;
    Py_ssize_t npobjs;
} Dest;

#define MAX_GCS 8                  /* GCS links whose datagrams the plane serves */
#define GCS_BATCH 16               /* datagrams per recvmmsg of a GCS link */
#define MAX_WATCH (MAX_GCS + 4)

/* A GCS link the plane serves (set_gcs): its reads, the rest of a read kept, and its counters' deltas. */
typedef struct {
    int enabled;                   /* no admission, no rate limit: served in C (else its fd goes to Python) */
    PyObject *link, *counters, *splitter;
    int multi;                     /* link.multi_peer when the pump was made: frames also go to its other peers */
    int any_source;                /* a fixed peer (set_fixed_peer): every datagram is that peer's */
    double rate_hz, rate_burst;    /* the peers' token bucket (Link.set_peer_limits; rate 0: none) */
    unsigned char *bufs;           /* GCS_BATCH * DGRAM_MAX */
    struct mmsghdr rmsg[GCS_BATCH];
    struct iovec riov[GCS_BATCH];
    struct sockaddr_storage raddr[GCS_BATCH];
    int lo_held, lo_next, lo_n, was_held;
    double lo_now;
    long long bytes_in, frames_in, rate_limited;
    PyObject *handed;              /* datagrams handed over in this run (a list) or NULL */
} Gcs;

typedef struct {
    PyObject_HEAD
    int vfd;
    int epfd;                      /* epoll: the vehicle socket and the extra fds of the last run() */
    int nreg;
    int regfds[MAX_EXTRA];
    int stamped;
    unsigned char table[65536 * 4];
    int has_peer, any_source;
    Addr vpeer;
    unsigned char sysids[32];
    Py_ssize_t ndest;
    Dest *dests;
    /* the GCS side (set_gcs, set_down, set_vehicle_dest) */
    Dest vdest;                    /* the vehicle link as a destination of GCS frames */
    int has_vdest;
    Py_ssize_t ngcs;
    Gcs gcs[MAX_GCS];
    unsigned char dtable[65536 * 4];    /* GCS frames: known, crc_extra, action (0 forward, 1 hooks, 2 Python),
                                         * target_system offset + 1 */
    PyObject *hooks_down;          /* Router._hooks_down (msgid -> hooks) */
    PyObject *run_hooks, *route_down, *record_down;    /* Router._run_hooks, _route_down, _record_down or NULL */
    PyObject *guard_failed, *guard_rewrote;             /* Router._guard_failed, _guard_rewrote */
    PyTypeObject *header_type;     /* frames.FrameHeader, made here for a lone guard (set_header) */
    PyObject *header_fields[8];    /* its slots' descriptors, in the order of parse_header's arguments */
    PyObject *router;
    Py_ssize_t nwatch;             /* (object, attribute, value): a Python call that changed one stops the run */
    PyObject *watch_obj[MAX_WATCH], *watch_name[MAX_WATCH];
    long long watch_val[MAX_WATCH];
    int stop;                      /* a Python call changed what the plane routes by: return to Python */
    long long gcs_served;          /* GCS frames served, in all */
    Py_ssize_t nslots;
    PyObject *slots[MAX_SLOTS];
    Py_ssize_t nsinks;
    PyObject *sinks[MAX_SLOTS];    /* the sinks' record_batch methods (Router.add_sink: the tlog) */
    long long sink_errors;         /* record_batch calls that raised (the frames went on regardless) */
    int slot_sys[MAX_SLOTS], slot_comp[MAX_SLOTS];
    /* the newest served frame of each slot in the current read (stored in the LatestFrame after the read) */
    unsigned char slot_buf[MAX_SLOTS][FRAME_MAX];
    Py_ssize_t slot_len[MAX_SLOTS];
    double slot_t[MAX_SLOTS];
    long long slot_n[MAX_SLOTS];
    /* LatestFrame.trip of each slot (read with the sources): a LOCAL_POSITION_NED frame outside the box is
     * handed to the Python path, which keeps it and calls the slot's on_trip (router.trip_out) */
    int trip_on[MAX_SLOTS];
    double trip_zmin[MAX_SLOTS], trip_vzmin[MAX_SLOTS], trip_lagmin[MAX_SLOTS], trip_lagmax[MAX_SLOTS];
    unsigned char *bufs;           /* READ_BATCH * DGRAM_MAX */
    /* lo_held: the rest of a read a handed-over datagram interrupted is kept, datagrams [lo_next, lo_n) of the
     * buffers (maybe none: the socket is not read until the handed one was routed either way), read at
     * monotonic lo_now, lo_emptied: that read emptied the socket */
    int lo_held, lo_next, lo_n, lo_emptied;
    double lo_now;
    struct mmsghdr rmsg[READ_BATCH];
    struct iovec riov[READ_BATCH];
    struct sockaddr_storage raddr[READ_BATCH];
    char rctl[READ_BATCH][CMSG_SPACE(sizeof(struct timespec)) + 64];
    /* per datagram of a batch: frame offsets, lengths and slot numbers (-1: none) */
    Py_ssize_t fofs[MAX_FRAMES_DGRAM];
    Py_ssize_t flen[MAX_FRAMES_DGRAM];
    int fslot[MAX_FRAMES_DGRAM];
} Plane;

static PyObject *s_frame, *s_t, *s_count, *s_sysid, *s_compid, *s_trip, *s_current_peer, *s_last_rx, *s_arrival_t;
static PyObject *s_unroutable, *s_frames, *s_guard_drops, *s_tokens, *s_token_t, *s_rate_limited;
static PyObject *s_bytes_in, *s_frames_in, *s_unstamped, *s_frames_out, *s_bytes_out, *s_dropped, *s_no_peer;

/* The clock `id` in seconds, converted as time.time() / time.monotonic() convert it (ns, then one division). */
static double clock_s(clockid_t id) {
    struct timespec ts;
    long long ns;
    clock_gettime(id, &ts);
    ns = (long long)ts.tv_sec * 1000000000LL + ts.tv_nsec;
    return (double)ns / 1e9;
}

static double wall_s(void) { return clock_s(CLOCK_REALTIME); }

static double monotonic_s(void) { return clock_s(CLOCK_MONOTONIC); }

/* CRC-16/MCRF4XX (MAVLink's X.25 checksum), then the CRC_EXTRA byte: frames.x25_crc. */
static unsigned crc_accumulate(unsigned char b, unsigned crc) {
    unsigned char tmp = b ^ (unsigned char)(crc & 0xFF);
    tmp ^= (unsigned char)(tmp << 4);
    return ((crc >> 8) ^ ((unsigned)tmp << 8) ^ ((unsigned)tmp << 3) ^ ((unsigned)tmp >> 4)) & 0xFFFF;
}

static int parse_addr(PyObject *t, Addr *a) {
    int family, port;
    unsigned int flowinfo = 0, scope = 0;
    const char *raw;
    Py_ssize_t rawlen;
    if (!PyArg_ParseTuple(t, "iy#iII", &family, &raw, &rawlen, &port, &flowinfo, &scope))
        return -1;
    memset(a, 0, sizeof(*a));
    if (family == AF_INET && rawlen == 4) {
        struct sockaddr_in *s = (struct sockaddr_in *)&a->ss;
        s->sin_family = AF_INET;
        s->sin_port = htons((unsigned short)port);
        memcpy(&s->sin_addr, raw, 4);
        a->len = sizeof(*s);
    } else if (family == AF_INET6 && rawlen == 16) {
        struct sockaddr_in6 *s = (struct sockaddr_in6 *)&a->ss;
        s->sin6_family = AF_INET6;
        s->sin6_port = htons((unsigned short)port);
        s->sin6_flowinfo = htonl(flowinfo);
        s->sin6_scope_id = scope;
        memcpy(&s->sin6_addr, raw, 16);
        a->len = sizeof(*s);
    } else {
        PyErr_SetString(PyExc_ValueError, "address: (AF_INET, 4 bytes, ...) or (AF_INET6, 16 bytes, ...)");
        return -1;
    }
    return 0;
}

/* Whether a datagram's source is the vehicle peer: the same family, address and port (and, IPv6, flow
 * information and scope: Python's address tuples compare all four). */
static int same_addr(const struct sockaddr_storage *ss, const Addr *a) {
    if (ss->ss_family != a->ss.ss_family)
        return 0;
    if (ss->ss_family == AF_INET) {
        const struct sockaddr_in *x = (const struct sockaddr_in *)ss, *y = (const struct sockaddr_in *)&a->ss;
        return x->sin_port == y->sin_port && x->sin_addr.s_addr == y->sin_addr.s_addr;
    }
    if (ss->ss_family == AF_INET6) {
        const struct sockaddr_in6 *x = (const struct sockaddr_in6 *)ss, *y = (const struct sockaddr_in6 *)&a->ss;
        return x->sin6_port == y->sin6_port && x->sin6_flowinfo == y->sin6_flowinfo
               && x->sin6_scope_id == y->sin6_scope_id && !memcmp(&x->sin6_addr, &y->sin6_addr, 16);
    }
    return 0;
}

/* The address tuple Python's recvfrom gives (socketmodule.c makesockaddr). */
static PyObject *addr_tuple(const struct sockaddr_storage *ss) {
    char host[INET6_ADDRSTRLEN];
    if (ss->ss_family == AF_INET) {
        const struct sockaddr_in *s = (const struct sockaddr_in *)ss;
        inet_ntop(AF_INET, &s->sin_addr, host, sizeof(host));
        return Py_BuildValue("(si)", host, ntohs(s->sin_port));
    }
    if (ss->ss_family == AF_INET6) {
        const struct sockaddr_in6 *s = (const struct sockaddr_in6 *)ss;
        inet_ntop(AF_INET6, &s->sin6_addr, host, sizeof(host));
        return Py_BuildValue("(siII)", host, ntohs(s->sin6_port), ntohl(s->sin6_flowinfo), s->sin6_scope_id);
    }
    Py_RETURN_NONE;
}

/* The kernel's receive time (s, CLOCK_REALTIME) of a datagram, as kernel_time.stamp_of; 0: none. */
static int stamp_of(struct msghdr *m, double *wall) {
    struct cmsghdr *c;
    for (c = CMSG_FIRSTHDR(m); c != NULL; c = CMSG_NXTHDR(m, c)) {
        if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SO_TIMESTAMPNS
                && c->cmsg_len >= CMSG_LEN(sizeof(struct timespec))) {
            struct timespec ts;
            memcpy(&ts, CMSG_DATA(c), sizeof(ts));
            *wall = (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
            return 1;
        }
    }
    return 0;
}

static int add_counter(PyObject *obj, PyObject *name, long long delta) {
    PyObject *old, *d, *sum;
    int r;
    if (delta == 0)
        return 0;
    old = PyObject_GetAttr(obj, name);
    if (old == NULL)
        return -1;
    d = PyLong_FromLongLong(delta);
    if (d == NULL) {
        Py_DECREF(old);
        return -1;
    }
    sum = PyNumber_Add(old, d);
    Py_DECREF(old);
    Py_DECREF(d);
    if (sum == NULL)
        return -1;
    r = PyObject_SetAttr(obj, name, sum);
    Py_DECREF(sum);
    return r;
}

static void free_dest(Dest *d) {
    Py_ssize_t j;
    Py_CLEAR(d->counters);
    PyMem_Free(d->peers);
    d->peers = NULL;
    PyMem_Free(d->psys);
    d->psys = NULL;
    for (j = 0; j < d->npobjs; j++)
        Py_CLEAR(d->pobjs[j]);
    PyMem_Free(d->pobjs);
    d->pobjs = NULL;
    d->npobjs = 0;
    d->npeers = 0;
}

static void free_dests(Plane *p) {
    Py_ssize_t i;
    for (i = 0; i < p->ndest; i++)
        free_dest(&p->dests[i]);
    PyMem_Free(p->dests);
    p->dests = NULL;
    p->ndest = 0;
}

static int Plane_init(Plane *p, PyObject *args, PyObject *kw) {
    Py_buffer table;
    int i;
    if (!PyArg_ParseTuple(args, "iiy*", &p->vfd, &p->stamped, &table))
        return -1;
    if (p->epfd > 0)
        close(p->epfd);
    p->nreg = 0;
    p->epfd = epoll_create1(EPOLL_CLOEXEC);
    if (p->epfd < 0) {
        PyBuffer_Release(&table);
        PyErr_SetFromErrno(PyExc_OSError);
        return -1;
    }
    {
        struct epoll_event ev;
        memset(&ev, 0, sizeof(ev));
        ev.events = EPOLLIN;
        ev.data.fd = p->vfd;
        if (epoll_ctl(p->epfd, EPOLL_CTL_ADD, p->vfd, &ev) < 0) {
            PyBuffer_Release(&table);
            PyErr_SetFromErrno(PyExc_OSError);
            return -1;
        }
    }
    if (table.len != (Py_ssize_t)sizeof(p->table)) {
        PyBuffer_Release(&table);
        PyErr_SetString(PyExc_ValueError, "table: 65536 records of 4 bytes");
        return -1;
    }
    memcpy(p->table, table.buf, sizeof(p->table));
    PyBuffer_Release(&table);
    if (p->bufs == NULL) {
        p->bufs = PyMem_Malloc((size_t)READ_BATCH * DGRAM_MAX);
        if (p->bufs == NULL) {
            PyErr_NoMemory();
            return -1;
        }
    }
    for (i = 0; i < READ_BATCH; i++) {
        p->riov[i].iov_base = p->bufs + (size_t)i * DGRAM_MAX;
        p->riov[i].iov_len = DGRAM_MAX;
    }
    p->has_peer = 0;
    p->lo_held = 0;
    return 0;
}

static PyObject *Plane_set_table(Plane *p, PyObject *arg) {
    Py_buffer table;
    if (PyObject_GetBuffer(arg, &table, PyBUF_SIMPLE) < 0)
        return NULL;
    if (table.len != (Py_ssize_t)sizeof(p->table)) {
        PyBuffer_Release(&table);
        PyErr_SetString(PyExc_ValueError, "table: 65536 records of 4 bytes");
        return NULL;
    }
    memcpy(p->table, table.buf, sizeof(p->table));
    PyBuffer_Release(&table);
    Py_RETURN_NONE;
}

static PyObject *Plane_set_vehicle_peer(Plane *p, PyObject *args) {
    PyObject *addr;
    int any;
    Py_buffer sys;
    if (!PyArg_ParseTuple(args, "Opy*", &addr, &any, &sys))
        return NULL;
    if (sys.len != 32) {
        PyBuffer_Release(&sys);
        PyErr_SetString(PyExc_ValueError, "sysids: 32 bytes");
        return NULL;
    }
    memcpy(p->sysids, sys.buf, 32);
    PyBuffer_Release(&sys);
    p->any_source = any;
    if (addr == Py_None) {
        p->has_peer = 0;
    } else {
        if (parse_addr(addr, &p->vpeer) < 0)
            return NULL;
        p->has_peer = 1;
    }
    Py_RETURN_NONE;
}

/* One destination from (fd, counters, [addr, ...][, [sysids (32 bytes), ...], link sysids (32 bytes),
 * [Peer, ...]]): the optional part for the GCS side (targeted frames, the source peer). */
static int parse_dest(Dest *d, PyObject *t) {
    PyObject *counters, *addrs, *aseq, *psys = NULL, *pobjs = NULL;
    Py_buffer lsys = {0};
    Py_ssize_t j;
    int have_lsys = 0;
    if (!PyArg_ParseTuple(t, "iOO|Oy*O", &d->fd, &counters, &addrs, &psys, &lsys, &pobjs))
        return -1;
    have_lsys = lsys.obj != NULL;
    Py_INCREF(counters);
    d->counters = counters;
    memset(d->lsys, 0, 32);
    if (have_lsys) {
        if (lsys.len == 32)
            memcpy(d->lsys, lsys.buf, 32);
        PyBuffer_Release(&lsys);
    }
    aseq = PySequence_Fast(addrs, "addresses: a sequence");
    if (aseq == NULL)
        return -1;
    d->npeers = PySequence_Fast_GET_SIZE(aseq);
    d->peers = PyMem_Calloc(d->npeers ? (size_t)d->npeers : 1, sizeof(Addr));
    d->psys = PyMem_Calloc(d->npeers ? (size_t)d->npeers : 1, 32);
    if (d->peers == NULL || d->psys == NULL) {
        Py_DECREF(aseq);
        PyErr_NoMemory();
        return -1;
    }
    for (j = 0; j < d->npeers; j++) {
        if (parse_addr(PySequence_Fast_GET_ITEM(aseq, j), &d->peers[j]) < 0) {
            Py_DECREF(aseq);
            return -1;
        }
    }
    Py_DECREF(aseq);
    if (psys != NULL && psys != Py_None) {
        PyObject *sseq = PySequence_Fast(psys, "sysids: a sequence");
        if (sseq == NULL)
            return -1;
        for (j = 0; j < d->npeers && j < PySequence_Fast_GET_SIZE(sseq); j++) {
            Py_buffer b;
            if (PyObject_GetBuffer(PySequence_Fast_GET_ITEM(sseq, j), &b, PyBUF_SIMPLE) < 0) {
                Py_DECREF(sseq);
                return -1;
            }
            if (b.len == 32)
                memcpy(d->psys[j], b.buf, 32);
            PyBuffer_Release(&b);
        }
        Py_DECREF(sseq);
    }
    if (pobjs != NULL && pobjs != Py_None) {
        PyObject *oseq = PySequence_Fast(pobjs, "peers: a sequence");
        Py_ssize_t n;
        if (oseq == NULL)
            return -1;
        n = PySequence_Fast_GET_SIZE(oseq);
        d->pobjs = PyMem_Calloc(n ? (size_t)n : 1, sizeof(PyObject *));
        if (d->pobjs == NULL) {
            Py_DECREF(oseq);
            PyErr_NoMemory();
            return -1;
        }
        for (j = 0; j < n; j++) {
            d->pobjs[j] = PySequence_Fast_GET_ITEM(oseq, j);
            Py_INCREF(d->pobjs[j]);
        }
        d->npobjs = n;
        Py_DECREF(oseq);
    }
    return 0;
}

static PyObject *Plane_set_dests(Plane *p, PyObject *arg) {
    PyObject *seq = PySequence_Fast(arg, "dests: a sequence");
    Py_ssize_t n, i;
    if (seq == NULL)
        return NULL;
    free_dests(p);
    n = PySequence_Fast_GET_SIZE(seq);
    p->dests = PyMem_Calloc(n ? (size_t)n : 1, sizeof(Dest));
    if (p->dests == NULL) {
        Py_DECREF(seq);
        return PyErr_NoMemory();
    }
    for (i = 0; i < n; i++) {
        p->ndest = i + 1;
        if (parse_dest(&p->dests[i], PySequence_Fast_GET_ITEM(seq, i)) < 0)
            goto fail;
    }
    Py_DECREF(seq);
    Py_RETURN_NONE;
fail:
    Py_DECREF(seq);
    free_dests(p);
    return NULL;
}

/* set_vehicle_dest((fd, counters, [addr, ...], [sysids, ...], link sysids)) or None: the vehicle link as the
 * destination of the GCS frames the plane serves. */
static PyObject *Plane_set_vehicle_dest(Plane *p, PyObject *arg) {
    if (p->has_vdest)
        free_dest(&p->vdest);
    p->has_vdest = 0;
    if (arg == Py_None)
        Py_RETURN_NONE;
    if (parse_dest(&p->vdest, arg) < 0) {
        free_dest(&p->vdest);
        return NULL;
    }
    p->has_vdest = 1;
    Py_RETURN_NONE;
}

/* PySequence_Fast(arg) of at most `max` items (*n of them), or NULL with an exception. */
static PyObject *bounded_seq(PyObject *arg, const char *what, Py_ssize_t max, Py_ssize_t *n) {
    PyObject *seq = PySequence_Fast(arg, what);
    if (seq == NULL)
        return NULL;
    *n = PySequence_Fast_GET_SIZE(seq);
    if (*n > max) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "too many items (%s)", what);
        return NULL;
    }
    return seq;
}

/* set_gcs([(link, splitter, multi, any_source, enabled, rate_hz, rate_burst), ...]): the GCS links (in the order
 * of set_dests) whose datagrams the plane serves when enabled, and their peers' rate limit (Link._over_rate). */
static PyObject *Plane_set_gcs(Plane *p, PyObject *arg) {
    Py_ssize_t n, i;
    PyObject *seq = bounded_seq(arg, "gcs: a sequence", MAX_GCS, &n);
    if (seq == NULL)
        return NULL;
    for (i = 0; i < n; i++) {
        Gcs *g = &p->gcs[i];
        PyObject *link, *splitter;
        int multi, any, enabled, j;
        double rate = 0.0, burst = 0.0;
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(seq, i), "OOppp|dd", &link, &splitter, &multi, &any, &enabled,
                              &rate, &burst)) {
            Py_DECREF(seq);
            return NULL;
        }
        Py_INCREF(link);
        Py_XSETREF(g->link, link);
        Py_INCREF(splitter);
        Py_XSETREF(g->splitter, splitter);
        Py_XSETREF(g->counters, PyObject_GetAttrString(link, "counters"));
        if (g->counters == NULL) {
            Py_DECREF(seq);
            return NULL;
        }
        g->multi = multi;
        g->any_source = any;
        g->enabled = enabled;
        g->rate_hz = rate;
        g->rate_burst = burst;
        if (g->bufs == NULL) {
            g->bufs = PyMem_Malloc((size_t)GCS_BATCH * DGRAM_MAX);
            if (g->bufs == NULL) {
                Py_DECREF(seq);
                return PyErr_NoMemory();
            }
            for (j = 0; j < GCS_BATCH; j++) {
                g->riov[j].iov_base = g->bufs + (size_t)j * DGRAM_MAX;
                g->riov[j].iov_len = DGRAM_MAX;
            }
        }
    }
    p->ngcs = n;
    Py_DECREF(seq);
    Py_RETURN_NONE;
}

/* set_down(table, hooks_down, run_hooks, route_down, record_down or None, router): the GCS frames' records (as
 * the vehicle's table: known, crc_extra, action 0 forward / 1 hooks / 2 Python, target_system offset + 1), the
 * router's hooks by msgid and its methods the plane calls: _run_hooks(link, frame, hooks), _route_down(link,
 * peer, frame, original) (a frame a hook changed, or after a call that changed the peers) and _record_down
 * (the sinks). */
static PyObject *Plane_set_down(Plane *p, PyObject *args) {
    Py_buffer table;
    PyObject *hooks, *run_hooks, *route_down, *record_down, *router;
    if (!PyArg_ParseTuple(args, "y*OOOOO", &table, &hooks, &run_hooks, &route_down, &record_down, &router))
        return NULL;
    if (table.len != (Py_ssize_t)sizeof(p->dtable)) {
        PyBuffer_Release(&table);
        PyErr_SetString(PyExc_ValueError, "table: 65536 records of 4 bytes");
        return NULL;
    }
    memcpy(p->dtable, table.buf, sizeof(p->dtable));
    PyBuffer_Release(&table);
    Py_INCREF(hooks);
    Py_XSETREF(p->hooks_down, hooks);
    Py_INCREF(run_hooks);
    Py_XSETREF(p->run_hooks, run_hooks);
    Py_INCREF(route_down);
    Py_XSETREF(p->route_down, route_down);
    if (record_down == Py_None) {
        Py_CLEAR(p->record_down);
    } else {
        Py_INCREF(record_down);
        Py_XSETREF(p->record_down, record_down);
    }
    Py_INCREF(router);
    Py_XSETREF(p->router, router);
    Py_RETURN_NONE;
}

/* set_header(FrameHeader, guard_failed, guard_rewrote): a frame whose only hook is one guard is judged by a call
 * of that guard with a FrameHeader made here (its slots set as parse_header sets them); what it raised goes to
 * Router._guard_failed(guard, msgid, exception), what it changed to Router._guard_rewrote(link, peer, guard,
 * header, out, original): Router._run_hooks's steps for that case. */
static PyObject *Plane_set_header(Plane *p, PyObject *args) {
    static const char *names[8] = {"version", "payload_len", "incompat_flags", "seq", "sysid", "compid", "msgid",
                                   "signed"};
    PyObject *type, *failed, *rewrote;
    int i;
    if (!PyArg_ParseTuple(args, "O!OO", &PyType_Type, &type, &failed, &rewrote))
        return NULL;
    for (i = 0; i < 8; i++) {
        PyObject *d = PyObject_GetAttrString(type, names[i]);
        if (d == NULL)
            return NULL;
        if (Py_TYPE(d)->tp_descr_set == NULL) {
            Py_DECREF(d);
            PyErr_Format(PyExc_TypeError, "FrameHeader.%s: not a slot", names[i]);
            return NULL;
        }
        Py_XSETREF(p->header_fields[i], d);
    }
    Py_INCREF(type);
    Py_XSETREF(p->header_type, (PyTypeObject *)type);
    Py_INCREF(failed);
    Py_XSETREF(p->guard_failed, failed);
    Py_INCREF(rewrote);
    Py_XSETREF(p->guard_rewrote, rewrote);
    Py_RETURN_NONE;
}

/* frames.parse_header(frame) of a frame split_down took (a new FrameHeader, or NULL: an error). */
static PyObject *make_header(Plane *p, const unsigned char *f) {
    PyTypeObject *t = p->header_type;
    long v[8];
    PyObject *h;
    int i;
    if (f[0] == 0xFD) {
        long msgid = f[7] | (f[8] << 8) | ((long)f[9] << 16);
        long fields[8] = {2, f[1], f[2], f[4], f[5], f[6], msgid, (f[2] & 1) != 0};
        memcpy(v, fields, sizeof(v));
    } else {
        long fields[8] = {1, f[1], 0, f[2], f[3], f[4], f[5], 0};
        memcpy(v, fields, sizeof(v));
    }
    h = t->tp_alloc(t, 0);
    if (h == NULL)
        return NULL;
    for (i = 0; i < 8; i++) {
        PyObject *x = i == 7 ? PyBool_FromLong(v[i]) : PyLong_FromLong(v[i]);
        int r;
        if (x == NULL) {
            Py_DECREF(h);
            return NULL;
        }
        r = Py_TYPE(p->header_fields[i])->tp_descr_set(p->header_fields[i], h, x);
        Py_DECREF(x);
        if (r < 0) {
            Py_DECREF(h);
            return NULL;
        }
    }
    return h;
}

/* set_watch([(object, attribute name, value), ...]): what the plane's tables were made from (the links'
 * peers_version, the router's hooks_version); a Python call (a hook) that changes one ends the run. */
static PyObject *Plane_set_watch(Plane *p, PyObject *arg) {
    Py_ssize_t n, i;
    PyObject *seq = bounded_seq(arg, "watch: a sequence", MAX_WATCH, &n);
    if (seq == NULL)
        return NULL;
    for (i = 0; i < p->nwatch; i++) {
        Py_CLEAR(p->watch_obj[i]);
        Py_CLEAR(p->watch_name[i]);
    }
    p->nwatch = 0;
    for (i = 0; i < n; i++) {
        PyObject *obj, *name;
        long long v;
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(seq, i), "OUL", &obj, &name, &v)) {
            Py_DECREF(seq);
            return NULL;
        }
        Py_INCREF(obj);
        Py_INCREF(name);
        p->watch_obj[i] = obj;
        p->watch_name[i] = name;
        p->watch_val[i] = v;
        p->nwatch = i + 1;
    }
    Py_DECREF(seq);
    Py_RETURN_NONE;
}

/* Whether a watched value changed (a Python call changed the peers or the hooks). -1: a Python error. */
static int watched_changed(Plane *p) {
    Py_ssize_t i;
    for (i = 0; i < p->nwatch; i++) {
        PyObject *v = PyObject_GetAttr(p->watch_obj[i], p->watch_name[i]);
        long long x;
        if (v == NULL)
            return -1;
        x = PyLong_AsLongLong(v);
        Py_DECREF(v);
        if (x == -1 && PyErr_Occurred())
            return -1;
        if (x != p->watch_val[i])
            return 1;
    }
    return 0;
}

/* Replaces the objects in `items` (holding *count of them, at most MAX_SLOTS) by those of the sequence arg. */
static PyObject *set_objects(PyObject **items, Py_ssize_t *count, PyObject *arg, const char *what) {
    PyObject *seq = PySequence_Fast(arg, what);
    Py_ssize_t n, i;
    if (seq == NULL)
        return NULL;
    n = PySequence_Fast_GET_SIZE(seq);
    if (n > MAX_SLOTS) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "too many items (%s)", what);
        return NULL;
    }
    for (i = 0; i < *count; i++)
        Py_CLEAR(items[i]);
    for (i = 0; i < n; i++) {
        items[i] = PySequence_Fast_GET_ITEM(seq, i);
        Py_INCREF(items[i]);
    }
    *count = n;
    Py_DECREF(seq);
    Py_RETURN_NONE;
}

static PyObject *Plane_set_slots(Plane *p, PyObject *arg) {
    return set_objects(p->slots, &p->nslots, arg, "slots: a sequence");
}

static PyObject *Plane_set_sinks(Plane *p, PyObject *arg) {
    return set_objects(p->sinks, &p->nsinks, arg, "sinks: a sequence");
}

/* Show one served datagram's frames to the sinks, as the Python pump does before it handles them:
 * record_batch([(frame,), ...], time.time()). A sink that raises is counted (sink_errors), not fatal. */
static int record(Plane *p, const unsigned char *b, int nf) {
    PyObject *raws, *t;
    Py_ssize_t s;
    int f;
    if (p->nsinks == 0)
        return 0;
    raws = PyList_New(nf);
    if (raws == NULL)
        return -1;
    for (f = 0; f < nf; f++) {
        PyObject *fr = PyBytes_FromStringAndSize((const char *)b + p->fofs[f], p->flen[f]);
        PyObject *tup = fr ? PyTuple_Pack(1, fr) : NULL;
        Py_XDECREF(fr);
        if (tup == NULL) {
            Py_DECREF(raws);
            return -1;
        }
        PyList_SET_ITEM(raws, f, tup);
    }
    t = PyFloat_FromDouble(wall_s());
    if (t == NULL) {
        Py_DECREF(raws);
        return -1;
    }
    for (s = 0; s < p->nsinks; s++) {
        PyObject *r = PyObject_CallFunctionObjArgs(p->sinks[s], raws, t, NULL);
        if (r == NULL) {
            PyErr_Clear();
            p->sink_errors += 1;
        }
        Py_XDECREF(r);
    }
    Py_DECREF(t);
    Py_DECREF(raws);
    return 0;
}

/* Send what each destination has queued (in order; a failed frame is dropped and counted, the rest go on:
 * UdpLink.send's `except OSError`). */
static void flush_dest(Dest *d) {
    {
        unsigned i = 0;
        while (i < d->nq) {
            int r = sendmmsg(d->fd, d->q + i, d->nq - i, MSG_DONTWAIT);
            if (r < 0) {
                if (errno == EINTR)
                    continue;
                d->dropped += 1;
                i += 1;
                continue;
            }
            for (int j = 0; j < r; j++) {
                d->frames_out += 1;
                d->bytes_out += (long long)d->qiov[i + j].iov_len;
            }
            i += (unsigned)r;
        }
        d->nq = 0;
    }
}

static void flush_sends(Plane *p) {
    Py_ssize_t k;
    for (k = 0; k < p->ndest; k++)
        flush_dest(&p->dests[k]);
    if (p->has_vdest)
        flush_dest(&p->vdest);
}

/* Queue one frame to peer j of destination d (a datagram; sent by flush_sends, in order). */
static void queue_peer(Plane *p, Dest *d, Py_ssize_t j, unsigned char *f, Py_ssize_t len) {
    struct mmsghdr *m;
    if (d->nq == SEND_BATCH)
        flush_sends(p);
    m = &d->q[d->nq];
    d->qiov[d->nq].iov_base = f;
    d->qiov[d->nq].iov_len = (size_t)len;
    memset(m, 0, sizeof(*m));
    m->msg_hdr.msg_name = &d->peers[j].ss;
    m->msg_hdr.msg_namelen = d->peers[j].len;
    m->msg_hdr.msg_iov = &d->qiov[d->nq];
    m->msg_hdr.msg_iovlen = 1;
    d->nq++;
}

/* UdpLink.send: every peer (none: dropped, no_peer). */
static void queue_all(Plane *p, Dest *d, unsigned char *f, Py_ssize_t len) {
    Py_ssize_t j;
    if (d->npeers == 0) {
        d->dropped += 1;
        d->no_peer += 1;
        return;
    }
    for (j = 0; j < d->npeers; j++)
        queue_peer(p, d, j, f, len);
}

/* Link.send_to_system: the peers that have shown `sysid` but peer `exclude` (-1: none); whether there was one. */
static int queue_system(Plane *p, Dest *d, unsigned sysid, Py_ssize_t exclude, unsigned char *f, Py_ssize_t len) {
    Py_ssize_t j;
    int sent = 0;
    for (j = 0; j < d->npeers; j++) {
        if (j != exclude && (d->psys[j][sysid >> 3] & (1u << (sysid & 7)))) {
            queue_peer(p, d, j, f, len);
            sent = 1;
        }
    }
    return sent;
}

/* Queue one frame to every peer of every destination (UdpLink.send; no peer: dropped, no_peer). */
static void queue_frame(Plane *p, unsigned char *f, Py_ssize_t len) {
    Py_ssize_t k, j;
    for (k = 0; k < p->ndest; k++) {
        Dest *d = &p->dests[k];
        if (d->npeers == 0) {
            d->dropped += 1;
            d->no_peer += 1;
            continue;
        }
        for (j = 0; j < d->npeers; j++)
            queue_peer(p, d, j, f, len);
    }
}

/* Cut one datagram into frames as FrameSplitter(stream=False) would, and decide whether it can be served here:
 * every byte in a frame of a known id with a good CRC, no incompat flag but signing, every source system one
 * the peer has shown (`sys`, 32-byte bitset; on a GCS link, else Link._screen: claims), no frame the Python
 * path must route (action 2). The vehicle's (`hooked` NULL, `table` = p->table): no frame an observer must see,
 * no non-zero target_system; the slots of its frames in p->fslot. A GCS link's (`table` = p->dtable): a frame
 * with hooks (action 1, *hooked set) only alone in its datagram. Returns the number of frames, or -1 (hand it to
 * Python). */
static int split(Plane *p, const unsigned char *table, const unsigned char *sys, const unsigned char *b,
                 Py_ssize_t n, int *hooked) {
    Py_ssize_t i = 0;
    int nf = 0;
    if (hooked != NULL)
        *hooked = 0;
    while (i < n) {
        Py_ssize_t hl, plen, flen, k, q;
        unsigned msgid, sysid, compid, crc;
        const unsigned char *rec;
        if (b[i] == 0xFD)
            hl = 10;
        else if (b[i] == 0xFE)
            hl = 6;
        else
            return -1;
        if (n - i < hl)
            return -1;
        plen = b[i + 1];
        if (hl == 10) {
            unsigned flags = b[i + 2];
            if (flags & ~1u)
                return -1;
            flen = 12 + plen + ((flags & 1u) ? 13 : 0);
            msgid = b[i + 7] | (b[i + 8] << 8) | ((unsigned)b[i + 9] << 16);
            sysid = b[i + 5];
            compid = b[i + 6];
        } else {
            flen = 8 + plen;
            msgid = b[i + 5];
            sysid = b[i + 3];
            compid = b[i + 4];
        }
        if (i + flen > n || msgid > 0xFFFF)
            return -1;
        rec = table + 4 * msgid;
        if (!rec[0] || rec[2] == 2)
            return -1;
        k = i + hl + plen;
        crc = 0xFFFF;
        for (q = i + 1; q < k; q++)
            crc = crc_accumulate(b[q], crc);
        crc = crc_accumulate(rec[1], crc);
        if (crc != (unsigned)(b[k] | (b[k + 1] << 8)))
            return -1;
        if (!(sys[sysid >> 3] & (1u << (sysid & 7))))
            return -1;
        p->fofs[nf] = i;
        p->flen[nf] = flen;
        if (hooked != NULL) {
            if (rec[2] == 1)
                *hooked = 1;
        } else {
            if (rec[2] == 0 && rec[3] && (Py_ssize_t)(rec[3] - 1) < plen && b[i + hl + rec[3] - 1])
                return -1;     /* targeted: the Python path routes it (_route_targeted) */
            p->fslot[nf] = (rec[2] == 1 && (int)sysid == p->slot_sys[rec[3]] && (int)compid == p->slot_comp[rec[3]])
                           ? rec[3] : -1;
        }
        nf++;
        i += flen;
    }
    if (hooked != NULL && *hooked && nf > 1)
        return -1;
    return nf;
}

/* Store the newest frame of each slot the read served (LatestFrame.frame, .t, .count += frames taken), before
 * its frames are sent, as the Python pump keeps a slot before it forwards the frame (a reader in another thread
 * that saw the frame forwarded finds it kept). */
static int flush_slots(Plane *p) {
    Py_ssize_t s;
    for (s = 0; s < p->nslots; s++) {
        PyObject *o;
        if (p->slot_n[s] == 0)
            continue;
        o = PyBytes_FromStringAndSize((const char *)p->slot_buf[s], p->slot_len[s]);
        if (o == NULL || PyObject_SetAttr(p->slots[s], s_frame, o) < 0) {
            Py_XDECREF(o);
            return -1;
        }
        Py_DECREF(o);
        o = PyFloat_FromDouble(p->slot_t[s]);
        if (o == NULL || PyObject_SetAttr(p->slots[s], s_t, o) < 0) {
            Py_XDECREF(o);
            return -1;
        }
        Py_DECREF(o);
        if (add_counter(p->slots[s], s_count, p->slot_n[s]) < 0)
            return -1;
        p->slot_n[s] = 0;
    }
    return 0;
}

static int read_slot_ids(Plane *p) {
    Py_ssize_t s;
    for (s = 0; s < p->nslots; s++) {
        PyObject *a = PyObject_GetAttr(p->slots[s], s_sysid), *b;
        if (a == NULL)
            return -1;
        b = PyObject_GetAttr(p->slots[s], s_compid);
        if (b == NULL) {
            Py_DECREF(a);
            return -1;
        }
        p->slot_sys[s] = (int)PyLong_AsLong(a);
        p->slot_comp[s] = (int)PyLong_AsLong(b);
        Py_DECREF(a);
        Py_DECREF(b);
        if (PyErr_Occurred())
            return -1;
        p->slot_n[s] = 0;
        a = PyObject_GetAttr(p->slots[s], s_trip);
        if (a == NULL)
            return -1;
        p->trip_on[s] = 0;
        if (a != Py_None) {
            double v[4];
            int i;
            if (!PyTuple_Check(a) || PyTuple_GET_SIZE(a) != 4) {
                Py_DECREF(a);
                PyErr_SetString(PyExc_TypeError, "LatestFrame.trip: None or a 4-tuple of floats");
                return -1;
            }
            for (i = 0; i < 4; i++)
                v[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(a, i));
            if (PyErr_Occurred()) {
                Py_DECREF(a);
                return -1;
            }
            p->trip_on[s] = 1;
            p->trip_zmin[s] = v[0];
            p->trip_vzmin[s] = v[1];
            p->trip_lagmin[s] = v[2];
            p->trip_lagmax[s] = v[3];
        }
        Py_DECREF(a);
    }
    return 0;
}

static float le_float(const unsigned char *q) {
    uint32_t u = (uint32_t)q[0] | ((uint32_t)q[1] << 8) | ((uint32_t)q[2] << 16) | ((uint32_t)q[3] << 24);
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}

/* router.trip_out: whether the LOCAL_POSITION_NED frame `fr` (its payload zero-extended) that arrived at `t`
 * is outside slot s's box. */
static int trip_out(Plane *p, int s, const unsigned char *fr, double t) {
    unsigned char pl[28];
    Py_ssize_t hl = fr[0] == 0xFD ? 10 : 6, plen = fr[1];
    double z, vz, lag;
    uint32_t boot_ms;
    memset(pl, 0, sizeof pl);
    memcpy(pl, fr + hl, (size_t)(plen < 28 ? plen : 28));
    boot_ms = (uint32_t)pl[0] | ((uint32_t)pl[1] << 8) | ((uint32_t)pl[2] << 16) | ((uint32_t)pl[3] << 24);
    z = (double)le_float(pl + 12);
    vz = (double)le_float(pl + 24);
    lag = t - boot_ms / 1000.0;
    return !(z >= p->trip_zmin[s] && vz >= p->trip_vzmin[s] && p->trip_lagmin[s] <= lag && lag <= p->trip_lagmax[s]);
}

/* What one run() served, for the counters it adds to before it returns. */
typedef struct {
    long long bytes_in, frames_in, unstamped, served;
    double arrival_t, last_read;
    int have_read;
} Acc;

/* The datagrams [from, to) of the receive buffers as Python's handed-over list [(data, addr, wall or None)]. */
static PyObject *hand_from(const unsigned char *bufs, struct mmsghdr *rmsg, const struct sockaddr_storage *raddr,
                           int is_stamped, int from, int to) {
    PyObject *handed = PyList_New(0);
    int d;
    if (handed == NULL)
        return NULL;
    for (d = from; d < to; d++) {
        PyObject *data, *addr, *st, *item;
        double wall = 0.0;
        int stamped = is_stamped ? stamp_of(&rmsg[d].msg_hdr, &wall) : 0;
        data = PyBytes_FromStringAndSize((const char *)bufs + (size_t)d * DGRAM_MAX, (Py_ssize_t)rmsg[d].msg_len);
        addr = addr_tuple(&raddr[d]);
        st = stamped ? PyFloat_FromDouble(wall) : (Py_INCREF(Py_None), Py_None);
        item = (data && addr && st) ? PyTuple_Pack(3, data, addr, st) : NULL;
        Py_XDECREF(data);
        Py_XDECREF(addr);
        Py_XDECREF(st);
        if (item == NULL || PyList_Append(handed, item) < 0) {
            Py_XDECREF(item);
            Py_DECREF(handed);
            return NULL;
        }
        Py_DECREF(item);
    }
    return handed;
}

static PyObject *hand(Plane *p, int from, int to) {
    return hand_from(p->bufs, p->rmsg, p->raddr, p->stamped, from, to);
}

/* ------------------------------------------------------------------------------------------ the GCS side */

/* A Python call from the plane raised: counted in the router's link_errors (as Router._serve counts what a
 * pump raised), and logged by the glue. */
static void python_failed(Plane *p) {
    PyErr_Clear();
    p->sink_errors += 1;
}

/* Router._record_down(frame, original) for the sinks; frame NULL: consumed (frame None), else forwarded. */
static void record_down(Plane *p, PyObject *frame, PyObject *original) {
    PyObject *r = PyObject_CallFunctionObjArgs(p->record_down, frame ? frame : Py_None, original, NULL);
    if (r == NULL)
        python_failed(p);
    Py_XDECREF(r);
}

/* Route one GCS frame of link k from its peer pi as Router._make_pump's handle does after the hooks: targeted
 * (_route_targeted) or to the vehicle, the other GCS links and the link's other peers; the sinks see it
 * (`original`: the frame as a bytes object, or NULL: made here when a sink needs it). */
static void route_frame_down(Plane *p, Py_ssize_t k, Py_ssize_t pi, unsigned char *f, Py_ssize_t len,
                             const unsigned char *rec, PyObject *original) {
    Dest *src = &p->dests[k];
    Gcs *g = &p->gcs[k];
    unsigned target = 0;
    Py_ssize_t j;
    PyObject *made = NULL;
    if (p->record_down != NULL && original == NULL) {
        made = PyBytes_FromStringAndSize((const char *)f, len);
        if (made == NULL) {
            python_failed(p);
            return;
        }
        original = made;
    }
    if (rec[3]) {
        Py_ssize_t hl = f[0] == 0xFD ? 10 : 6, ofs = rec[3] - 1;
        target = ofs < f[1] ? f[hl + ofs] : 0;
    }
    if (target) {
        int sent = 0;
        if ((p->vdest.lsys[target >> 3] & (1u << (target & 7))) && queue_system(p, &p->vdest, target, -1, f, len)) {
            sent = 1;
            if (p->record_down != NULL)
                record_down(p, original, original);
        }
        for (j = 0; j < p->ndest; j++)
            if (j != k && (p->dests[j].lsys[target >> 3] & (1u << (target & 7)))
                    && queue_system(p, &p->dests[j], target, -1, f, len))
                sent = 1;
        if (g->multi && (src->lsys[target >> 3] & (1u << (target & 7))) && queue_system(p, src, target, pi, f, len))
            sent = 1;
        if (!sent && (p->router == NULL || add_counter(p->router, s_unroutable, 1) < 0))
            python_failed(p);    /* (counted at once: rare, and read while the router runs) */
    } else {
        if (p->record_down != NULL)
            record_down(p, original, original);
        queue_all(p, &p->vdest, f, len);
        for (j = 0; j < p->ndest; j++)
            if (j != k)
                queue_all(p, &p->dests[j], f, len);
        if (g->multi && src->npeers > 1)
            for (j = 0; j < src->npeers; j++)
                if (j != pi)
                    queue_peer(p, src, j, f, len);
    }
    Py_XDECREF(made);
}

/* One GCS frame with hooks, alone in its datagram: Router._run_hooks(link, frame, hooks) (the one Python call
 * of a guarded frame), then routed here, or by Router._route_down when a hook changed it (or changed what the
 * plane routes by: then the run ends, p->stop). Returns -1 on a Python error the run cannot go on from. */
static int serve_hooked(Plane *p, Py_ssize_t k, Py_ssize_t pi, unsigned char *f, Py_ssize_t len) {
    Gcs *g = &p->gcs[k];
    Dest *src = &p->dests[k];
    unsigned msgid = f[0] == 0xFD ? (f[7] | (f[8] << 8) | ((unsigned)f[9] << 16)) : f[5];
    const unsigned char *rec = p->dtable + 4 * msgid;
    PyObject *frame, *key, *hooks, *res;
    int changed;
    frame = PyBytes_FromStringAndSize((const char *)f, len);
    if (frame == NULL)
        return -1;
    key = PyLong_FromUnsignedLong(msgid);
    if (key == NULL) {
        Py_DECREF(frame);
        return -1;
    }
    hooks = PyDict_GetItemWithError(p->hooks_down, key);       /* borrowed */
    Py_DECREF(key);
    if (hooks == NULL) {
        Py_DECREF(frame);
        if (PyErr_Occurred())
            return -1;
        p->stop = 1;             /* the table is older than the hooks: cannot happen (hooks_version is watched) */
        return 0;
    }
    Py_INCREF(hooks);
    flush_sends(p);              /* what went before goes out before anything a hook sends */
    if (p->header_type != NULL && PyTuple_CheckExact(hooks) && PyTuple_GET_SIZE(hooks) == 2
            && PyTuple_Check(PyTuple_GET_ITEM(hooks, 0)) && PyTuple_GET_SIZE(PyTuple_GET_ITEM(hooks, 0)) == 0
            && PyTuple_Check(PyTuple_GET_ITEM(hooks, 1)) && PyTuple_GET_SIZE(PyTuple_GET_ITEM(hooks, 1)) == 1) {
        /* one guard, no observer (every guarded message of the gateway): the guard is the one Python call */
        PyObject *guard = PyTuple_GET_ITEM(PyTuple_GET_ITEM(hooks, 1), 0), *header = make_header(p, f);
        if (header == NULL) {
            Py_DECREF(hooks);
            Py_DECREF(frame);
            return -1;
        }
        res = PyObject_CallFunctionObjArgs(guard, g->link, header, frame, NULL);
        if (res == NULL) {
            PyObject *t, *v, *tb, *r;
            if (!PyErr_ExceptionMatches(PyExc_Exception)) {      /* (KeyboardInterrupt, ...: not caught) */
                Py_DECREF(header);
                Py_DECREF(hooks);
                Py_DECREF(frame);
                return -1;
            }
            PyErr_Fetch(&t, &v, &tb);
            PyErr_NormalizeException(&t, &v, &tb);
            if (tb != NULL)
                PyException_SetTraceback(v, tb);
            r = PyObject_CallFunction(p->guard_failed, "OIO", guard, msgid, v);
            Py_XDECREF(t);
            Py_XDECREF(v);
            Py_XDECREF(tb);
            if (r == NULL)
                python_failed(p);
            Py_XDECREF(r);
            res = Py_None;       /* dropped */
            Py_INCREF(res);
        } else if (res == Py_None) {
            if (add_counter(p->router, s_guard_drops, 1) < 0)
                python_failed(p);
        } else if (res != frame) {
            PyObject *r = PyObject_CallFunctionObjArgs(p->guard_rewrote, g->link, src->pobjs[pi], guard, header, res,
                                                       frame, NULL);
            if (r == NULL)
                python_failed(p);
            Py_XDECREF(r);
            Py_DECREF(res);
            res = NULL;          /* routed (or dropped) by _guard_rewrote */
            Py_DECREF(header);
            Py_DECREF(hooks);
            changed = watched_changed(p);
            if (changed < 0 || read_slot_ids(p) < 0) {
                Py_DECREF(frame);
                return -1;
            }
            if (changed)
                p->stop = 1;
            Py_DECREF(frame);
            return 0;
        }
        Py_DECREF(header);
    } else {
        res = PyObject_CallFunctionObjArgs(p->run_hooks, g->link, frame, hooks, NULL);
    }
    Py_DECREF(hooks);
    changed = watched_changed(p);
    if (changed < 0 || read_slot_ids(p) < 0) {
        Py_XDECREF(res);
        Py_DECREF(frame);
        return -1;
    }
    if (res == NULL) {
        python_failed(p);        /* (_run_hooks catches what the hooks raise: a bug) */
    } else if (res == Py_None) {
        if (p->record_down != NULL)
            record_down(p, NULL, frame);
    } else if (res == frame && !changed) {
        route_frame_down(p, k, pi, f, len, rec, frame);
    } else {
        PyObject *r = PyObject_CallFunctionObjArgs(p->route_down, g->link, src->pobjs[pi], res, frame, NULL);
        if (r == NULL)
            python_failed(p);
        Py_XDECREF(r);
        if (watched_changed(p) != 0)
            changed = 1;
        PyErr_Clear();
    }
    if (changed)
        p->stop = 1;
    Py_XDECREF(res);
    Py_DECREF(frame);
    return 0;
}

/* Link._over_rate(peer, n, now): take n frames from the peer's token bucket (peer.tokens, peer.token_t, the same
 * operations on doubles); 1 when it has not got them (the datagram is dropped, counted in rate_limited), 0 when
 * it has, -1 on a Python error. */
static int over_rate(Gcs *g, PyObject *peer, int n, double now) {
    PyObject *o;
    double tokens, token_t, t;
    int over;
    if ((o = PyObject_GetAttr(peer, s_tokens)) == NULL)
        return -1;
    tokens = PyFloat_AsDouble(o);
    Py_DECREF(o);
    if ((o = PyObject_GetAttr(peer, s_token_t)) == NULL)
        return -1;
    token_t = PyFloat_AsDouble(o);
    Py_DECREF(o);
    if (PyErr_Occurred())
        return -1;
    t = tokens + (now - token_t) * g->rate_hz;
    if (t > g->rate_burst)
        t = g->rate_burst;
    over = t < (double)n;
    if (!over)
        t = t - (double)n;
    if ((o = PyFloat_FromDouble(now)) == NULL)
        return -1;
    if (PyObject_SetAttr(peer, s_token_t, o) < 0) {
        Py_DECREF(o);
        return -1;
    }
    Py_DECREF(o);
    if ((o = PyFloat_FromDouble(t)) == NULL)
        return -1;
    if (PyObject_SetAttr(peer, s_tokens, o) < 0) {
        Py_DECREF(o);
        return -1;
    }
    Py_DECREF(o);
    if (over)
        g->rate_limited += n;
    return over;
}

/* Serve the datagrams [from, nrecv) of one read of GCS link k (made at monotonic `now`) in order, up to the
 * first one that needs Python (handed over, g->handed; the rest kept: g->lo_*) or a hook call that changed the
 * peers or the hooks (p->stop; the rest kept). Returns -1 on a Python error. */
static int serve_gcs_read(Plane *p, Py_ssize_t k, int from, int nrecv, double now) {
    Gcs *g = &p->gcs[k];
    Dest *src = &p->dests[k];
    PyObject *tnow = NULL;
    int d, handed = 0;
    for (d = from; d < nrecv && !p->stop; d++) {
        unsigned char *b = g->bufs + (size_t)d * DGRAM_MAX;
        Py_ssize_t n = (Py_ssize_t)g->rmsg[d].msg_len, pi = -1, j;
        int nf, f, hooked = 0;
        if (g->any_source) {
            pi = src->npeers == 1 ? 0 : -1;
        } else {
            for (j = 0; j < src->npeers; j++)
                if (same_addr(&g->raddr[d], &src->peers[j])) {
                    pi = j;
                    break;
                }
        }
        nf = (pi >= 0 && pi < src->npobjs) ? split(p, p->dtable, src->psys[pi], b, n, &hooked) : -1;
        if (nf <= 0) {
            handed = 1;
            break;
        }
        g->bytes_in += n;
        g->frames_in += nf;
        p->gcs_served += nf;
        if (tnow == NULL && (tnow = PyFloat_FromDouble(now)) == NULL)
            goto error;
        /* UdpLink.read_raw: peer.last_rx and the link's arrival_t (its read time), the rate limit; handle:
         * current_peer */
        if (PyObject_SetAttr(src->pobjs[pi], s_last_rx, tnow) < 0 || PyObject_SetAttr(g->link, s_arrival_t, tnow) < 0)
            goto error;
        if (g->rate_hz > 0) {
            int over = over_rate(g, src->pobjs[pi], nf, now);
            if (over < 0)
                goto error;
            if (over)
                continue;
        }
        if (PyObject_SetAttr(g->link, s_current_peer, src->pobjs[pi]) < 0)
            goto error;
        if (hooked) {
            if (serve_hooked(p, k, pi, b + p->fofs[0], p->flen[0]) < 0)
                goto error;
        } else {
            for (f = 0; f < nf; f++) {
                unsigned char *fr = b + p->fofs[f];
                unsigned msgid = fr[0] == 0xFD ? (fr[7] | (fr[8] << 8) | ((unsigned)fr[9] << 16)) : fr[5];
                route_frame_down(p, k, pi, fr, p->flen[f], p->dtable + 4 * msgid, NULL);
            }
        }
    }
    Py_XDECREF(tnow);
    flush_sends(p);
    if (handed) {
        PyObject *h = hand_from(g->bufs, g->rmsg, g->raddr, 0, d, d + 1);
        if (h == NULL)
            return -1;
        if (g->handed == NULL) {
            g->handed = h;
        } else {
            int r = PyList_SetSlice(g->handed, PY_SSIZE_T_MAX, PY_SSIZE_T_MAX, h);
            Py_DECREF(h);
            if (r < 0)
                return -1;
        }
        d += 1;
    }
    if (d < nrecv) {             /* the rest of the read: served by the next run() that may */
        g->lo_held = 1;
        g->lo_next = d;
        g->lo_n = nrecv;
        g->lo_now = now;
    }
    return 0;
error:
    Py_XDECREF(tnow);
    flush_sends(p);
    return -1;
}

/* One read of GCS link k (GCS_BATCH datagrams at most) served. Returns -1 on a Python error, 1 when the socket
 * gave an error to read (the Python path's: its fd goes to the ready ones), else 0. */
static int read_gcs(Plane *p, Py_ssize_t k) {
    Gcs *g = &p->gcs[k];
    int i, nrecv;
    double now = monotonic_s();
    for (i = 0; i < GCS_BATCH; i++) {
        memset(&g->rmsg[i].msg_hdr, 0, sizeof(struct msghdr));
        g->rmsg[i].msg_hdr.msg_name = &g->raddr[i];
        g->rmsg[i].msg_hdr.msg_namelen = sizeof(g->raddr[i]);
        g->rmsg[i].msg_hdr.msg_iov = &g->riov[i];
        g->rmsg[i].msg_hdr.msg_iovlen = 1;
    }
    nrecv = recvmmsg(p->dests[k].fd, g->rmsg, GCS_BATCH, MSG_DONTWAIT, NULL);
    if (nrecv < 0)
        return (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) ? 0 : 1;
    return serve_gcs_read(p, k, 0, nrecv, now) < 0 ? -1 : 0;
}

/* Serve the datagrams [from, nrecv) of one read (made at monotonic `now`; `emptied`: it emptied the socket) in
 * order, up to the first one that needs Python: that one is handed over (*handed) and the rest of the read is
 * kept here (lo_*), served by the next run() before the socket is read again (UdpLink reads no further
 * than the handed datagram meanwhile: `plane_holds`). Returns -1 on a Python error. */
static int serve_read(Plane *p, int from, int nrecv, double now, int emptied, double wall_offset,
                      double *drained_t, Acc *a, PyObject **handed) {
    int d;
    a->have_read = 1;
    a->last_read = now;
    for (d = from; d < nrecv; d++) {
        unsigned char *b = p->bufs + (size_t)d * DGRAM_MAX;
        Py_ssize_t n = (Py_ssize_t)p->rmsg[d].msg_len;
        double wall = 0.0, t;
        int stamped = 0, nf, f;
        if (p->stamped)
            stamped = stamp_of(&p->rmsg[d].msg_hdr, &wall);
        nf = (p->any_source || same_addr(&p->raddr[d], &p->vpeer)) ? split(p, p->table, p->sysids, b, n, NULL) : -1;
        if (nf > 0 && p->stamped && stamped) {
            t = wall - wall_offset;
            if (t < *drained_t - CLOCK_STEP_S || (t > now + CLOCK_STEP_S && t > monotonic_s() + CLOCK_STEP_S))
                nf = -1;         /* the wall clock was stepped: the Python path takes the offset again */
            else
                t = t < *drained_t ? *drained_t : (t > now ? now : t);
        } else {
            t = now;
        }
        for (f = 0; f < nf; f++)
            if (p->fslot[f] >= 0 && p->trip_on[p->fslot[f]] && trip_out(p, p->fslot[f], b + p->fofs[f], t)) {
                nf = -1;         /* outside its slot's box: the Python path keeps it and calls on_trip */
                break;
            }
        if (nf <= 0)
            break;
        if (record(p, b, nf) < 0) {
            flush_sends(p);
            return -1;
        }
        if (p->stamped && !stamped)
            a->unstamped += 1;
        a->arrival_t = t;
        a->bytes_in += n;
        a->frames_in += nf;
        a->served += nf;
        for (f = 0; f < nf; f++) {
            int s = p->fslot[f];
            if (s >= 0) {
                memcpy(p->slot_buf[s], b + p->fofs[f], (size_t)p->flen[f]);
                p->slot_len[s] = p->flen[f];
                p->slot_t[s] = t;
                p->slot_n[s] += 1;
            }
            queue_frame(p, b + p->fofs[f], p->flen[f]);
        }
    }
    if (flush_slots(p) < 0) {
        flush_sends(p);
        return -1;
    }
    flush_sends(p);              /* before Python routes the handed datagram: in order */
    if (d < nrecv) {
        *handed = hand(p, d, d + 1);
        if (*handed == NULL)
            return -1;
        /* kept even when the handed one was the read's last: the Python path then reads the socket no further
         * than it (it would read on, ahead of this plane), and drained_t is this read's once it was routed */
        p->lo_held = 1;
        p->lo_next = d + 1;
        p->lo_n = nrecv;
        p->lo_now = now;
        p->lo_emptied = emptied;
        return 0;
    }
    if (emptied)
        *drained_t = now;        /* the socket was emptied: read_raw's recv that would block */
    return 0;
}

/* Keep the epoll set to the vehicle socket and `fds` (re-registered only when they changed: the router's GCS
 * links and wake-up pipe, the same for the plane's life; an fd closed is dropped from the set by the kernel). */
static int register_extra(Plane *p, const int *fds, int n) {
    int i;
    struct epoll_event ev;
    if (n == p->nreg && !memcmp(fds, p->regfds, (size_t)n * sizeof(int)))
        return 0;
    for (i = 0; i < p->nreg; i++)
        epoll_ctl(p->epfd, EPOLL_CTL_DEL, p->regfds[i], NULL);     /* (EBADF: closed, gone already) */
    p->nreg = 0;
    for (i = 0; i < n; i++) {
        memset(&ev, 0, sizeof(ev));
        ev.events = EPOLLIN;
        ev.data.fd = fds[i];
        if (epoll_ctl(p->epfd, EPOLL_CTL_ADD, fds[i], &ev) < 0 && errno != EEXIST) {
            PyErr_SetFromErrno(PyExc_OSError);
            return -1;
        }
        p->regfds[p->nreg++] = fds[i];
    }
    return 0;
}

/* One destination's counters, added to its Python counters and zeroed (`flush_counters`). */
static int add_dest_counters(Dest *d) {
    if (add_counter(d->counters, s_frames_out, d->frames_out) < 0
            || add_counter(d->counters, s_bytes_out, d->bytes_out) < 0
            || add_counter(d->counters, s_dropped, d->dropped) < 0
            || add_counter(d->counters, s_no_peer, d->no_peer) < 0)
        return -1;
    d->frames_out = d->bytes_out = d->dropped = d->no_peer = 0;
    return 0;
}

/* The counters a run keeps (the vehicle's in `a`, the destinations', the GCS links'), added to the Python
 * objects and zeroed: at the end of a run, and before it calls on_due. */
static int flush_counters(Plane *p, PyObject *vcounters, Acc *a) {
    Py_ssize_t i;
    if (add_counter(vcounters, s_bytes_in, a->bytes_in) < 0 || add_counter(vcounters, s_frames_in, a->frames_in) < 0
            || add_counter(vcounters, s_unstamped, a->unstamped) < 0)
        return -1;
    a->bytes_in = a->frames_in = a->unstamped = 0;
    for (i = 0; i < p->ndest; i++)
        if (add_dest_counters(&p->dests[i]) < 0)
            return -1;
    if (p->has_vdest && add_dest_counters(&p->vdest) < 0)
        return -1;
    for (i = 0; i < p->ngcs; i++) {
        Gcs *g = &p->gcs[i];
        if (add_counter(g->counters, s_bytes_in, g->bytes_in) < 0 || add_counter(g->counters, s_frames_in, g->frames_in) < 0
                || add_counter(g->counters, s_rate_limited, g->rate_limited) < 0
                || add_counter(g->splitter, s_frames, g->frames_in) < 0)
            return -1;
        g->bytes_in = g->frames_in = g->rate_limited = 0;
    }
    return 0;
}

/* The time is up (see on_due in the header): 1 when the run goes on (deadline, wall offset and slot sources
 * renewed), 0 when it ends, -1 on an error. */
static int call_due(Plane *p, PyObject *on_due, PyObject *vcounters, Acc *a, double drained_t, double *deadline,
                    double *wall_offset) {
    PyObject *res, *out;
    Py_ssize_t i;
    double timeout, offset;
    for (i = 0; i < p->ngcs; i++)
        if (p->gcs[i].handed != NULL || p->gcs[i].lo_held != p->gcs[i].was_held)
            return 0;
    if (p->lo_held)                  /* the rest of a read kept: the Python path's turn comes first */
        return 0;
    if (flush_counters(p, vcounters, a) < 0)
        return -1;
    if (a->have_read)
        res = Py_BuildValue("(LdddLi)", a->served, a->arrival_t, drained_t, a->last_read, p->sink_errors, p->lo_held);
    else
        res = Py_BuildValue("(LddOLi)", a->served, a->arrival_t, drained_t, Py_None, p->sink_errors, p->lo_held);
    if (res == NULL)
        return -1;
    p->sink_errors = 0;
    a->served = 0;
    a->arrival_t = -1.0 / 0.0;
    a->last_read = -1.0;
    a->have_read = 0;
    out = PyObject_CallOneArg(on_due, res);
    Py_DECREF(res);
    if (out == NULL)
        return -1;
    if (out == Py_None) {
        Py_DECREF(out);
        return 0;
    }
    if (!PyArg_ParseTuple(out, "dd", &timeout, &offset)) {
        Py_DECREF(out);
        return -1;
    }
    Py_DECREF(out);
    if (read_slot_ids(p) < 0)
        return -1;
    *wall_offset = offset;
    *deadline = monotonic_s() + (timeout > 0 ? timeout : 0);
    return 1;
}

static PyObject *Plane_run(Plane *p, PyObject *args) {
    double timeout, wall_offset, drained_t, deadline;
    int serve, vehicle_ready = 0, gserve = 0;
    PyObject *extra, *vcounters, *eseq, *ready = NULL, *handed = NULL, *result = NULL, *gout = NULL, *on_due = NULL;
    Py_ssize_t nextra, i;
    int efds[MAX_EXTRA];
    struct epoll_event evs[MAX_EXTRA + 1];
    Acc a = {0, 0, 0, 0, -1.0 / 0.0, -1.0, 0};
    if (!PyArg_ParseTuple(args, "dOpddO|iO", &timeout, &extra, &serve, &wall_offset, &drained_t, &vcounters, &gserve,
                          &on_due))
        return NULL;
    if (on_due == Py_None)
        on_due = NULL;
    if (!p->has_vdest)
        gserve = 0;
    p->stop = 0;
    for (i = 0; i < p->ngcs; i++) {
        p->gcs[i].was_held = p->gcs[i].lo_held;
        if (!p->gcs[i].enabled)
            gserve &= ~(1 << i);
    }
    eseq = PySequence_Fast(extra, "extra_fds: a sequence");
    if (eseq == NULL)
        return NULL;
    nextra = PySequence_Fast_GET_SIZE(eseq);
    if (nextra > MAX_EXTRA) {
        Py_DECREF(eseq);
        PyErr_SetString(PyExc_ValueError, "too many fds");
        return NULL;
    }
    for (i = 0; i < nextra; i++)
        efds[i] = (int)PyLong_AsLong(PySequence_Fast_GET_ITEM(eseq, i));
    Py_DECREF(eseq);
    if (PyErr_Occurred())
        return NULL;
    if (register_extra(p, efds, (int)nextra) < 0)
        return NULL;
    if (read_slot_ids(p) < 0)
        return NULL;
    ready = PyList_New(0);
    if (ready == NULL)
        return NULL;
    if (!p->has_peer) {
        serve = 0;
        if (p->lo_held) {        /* no peer to serve them for: the rest of the read is the Python path's */
            p->lo_held = 0;
            if (p->lo_next < p->lo_n && (handed = hand(p, p->lo_next, p->lo_n)) == NULL)
                goto error;
        }
    }
    deadline = monotonic_s() + (timeout > 0 ? timeout : 0);
    while (handed == NULL && !p->stop) {
        int r, any_extra = 0, vehicle_in = 0, nrecv, ms, gcs_in = 0, gcs_break = 0;
        double now, left;
        if (gserve) {            /* the rest of GCS reads kept: served before their sockets are read */
            for (i = 0; i < p->ngcs && !p->stop; i++) {
                Gcs *g = &p->gcs[i];
                if ((gserve >> i & 1) && g->lo_held && g->handed == NULL) {
                    g->lo_held = 0;
                    if (serve_gcs_read(p, i, g->lo_next, g->lo_n, g->lo_now) < 0)
                        goto error;
                    if (g->handed != NULL)
                        gcs_break = 1;
                }
            }
            if (gcs_break || p->stop)
                break;
        }
        if (serve && p->lo_held) {
            /* the rest of a read a datagram handed over interrupted: served before the socket is read */
            int from = p->lo_next, to = p->lo_n;
            p->lo_held = 0;
            if (serve_read(p, from, to, p->lo_now, p->lo_emptied, wall_offset, &drained_t, &a, &handed) < 0)
                goto error;
            continue;
        }
        now = monotonic_s();
        left = deadline - now;
        if (left < 0)
            left = 0;
        ms = (int)ceil(left * 1e3);          /* rounded up, as select.epoll.poll rounds (the Python path) */
        Py_BEGIN_ALLOW_THREADS
        r = epoll_wait(p->epfd, evs, MAX_EXTRA + 1, ms);
        Py_END_ALLOW_THREADS
        if (r < 0) {
            if (errno == EINTR) {
                if (PyErr_CheckSignals() < 0)
                    goto error;
                break;               /* a signal: let Python look at its stop flag */
            }
            PyErr_SetFromErrno(PyExc_OSError);
            goto error;
        }
        if (r == 0)
            goto due;
        for (i = 0; i < r; i++) {
            PyObject *fd;
            Py_ssize_t k;
            if (evs[i].data.fd == p->vfd) {
                vehicle_in = 1;
                continue;
            }
            for (k = 0; k < p->ngcs; k++)
                if (p->dests[k].fd == evs[i].data.fd)
                    break;
            if (k < p->ngcs && (gserve >> k & 1) && !p->gcs[k].lo_held && p->gcs[k].handed == NULL) {
                gcs_in |= 1 << k;
                continue;
            }
            fd = PyLong_FromLong(evs[i].data.fd);
            if (fd == NULL || PyList_Append(ready, fd) < 0) {
                Py_XDECREF(fd);
                goto error;
            }
            Py_DECREF(fd);
            any_extra = 1;
        }
        if (gcs_in) {            /* the GCS links' datagrams, each link's one read */
            Py_ssize_t k;
            for (k = 0; k < p->ngcs; k++) {
                int rr;
                if (!(gcs_in >> k & 1))
                    continue;
                if (p->stop) {
                    any_extra = 1;       /* not read: its fd stays ready for the next run */
                    break;
                }
                rr = read_gcs(p, k);
                if (rr < 0)
                    goto error;
                if (rr > 0) {            /* an error to read: the Python path's */
                    PyObject *fd = PyLong_FromLong(p->dests[k].fd);
                    if (fd == NULL || PyList_Append(ready, fd) < 0) {
                        Py_XDECREF(fd);
                        goto error;
                    }
                    Py_DECREF(fd);
                    any_extra = 1;
                }
                if (p->gcs[k].handed != NULL)
                    gcs_break = 1;
            }
            if (gcs_break || p->stop)
                break;           /* (a vehicle datagram ready stays in its socket for the next run) */
            if (!vehicle_in) {
                if (any_extra)
                    break;
                if (monotonic_s() >= deadline)
                    goto due;
                continue;
            }
        }
        if (!vehicle_in) {
            if (any_extra)
                break;
            continue;
        }
        if (!serve) {
            vehicle_ready = 1;
            break;
        }
        /* one read of the vehicle link: UdpLink.read_raw's, READ_BATCH datagrams at most */
        now = monotonic_s();
        for (i = 0; i < READ_BATCH; i++) {
            memset(&p->rmsg[i].msg_hdr, 0, sizeof(struct msghdr));
            p->rmsg[i].msg_hdr.msg_name = &p->raddr[i];
            p->rmsg[i].msg_hdr.msg_namelen = sizeof(p->raddr[i]);
            p->rmsg[i].msg_hdr.msg_iov = &p->riov[i];
            p->rmsg[i].msg_hdr.msg_iovlen = 1;
            p->rmsg[i].msg_hdr.msg_control = p->rctl[i];
            p->rmsg[i].msg_hdr.msg_controllen = sizeof(p->rctl[i]);
        }
        nrecv = recvmmsg(p->vfd, p->rmsg, READ_BATCH, MSG_DONTWAIT, NULL);
        if (nrecv < 0) {
            if (errno == EAGAIN || errno == EWOULDBLOCK) {
                drained_t = now;
                if (any_extra)
                    break;
                continue;
            }
            vehicle_ready = 1;       /* an error to read (ICMP unreachable, ...): the Python path's */
            break;
        }
        if (serve_read(p, 0, nrecv, now, nrecv < READ_BATCH, wall_offset, &drained_t, &a, &handed) < 0)
            goto error;
        if (handed != NULL || any_extra)
            break;
        if (monotonic_s() >= deadline)
            goto due;
        continue;
    due:                         /* the time is up, nothing for Python: on_due, or the run ends */
        if (on_due == NULL || handed != NULL || p->stop || vehicle_ready || PyList_GET_SIZE(ready) > 0)
            break;
        {
            int go = call_due(p, on_due, vcounters, &a, drained_t, &deadline, &wall_offset);
            if (go < 0)
                goto error;
            if (go == 0)
                break;
        }
    }
    /* the counters, as the Python path keeps them */
    if (flush_counters(p, vcounters, &a) < 0)
        goto error;
    for (i = 0; i < p->ngcs; i++) {
        Gcs *g = &p->gcs[i];
        if (g->handed != NULL || g->lo_held != g->was_held) {
            PyObject *item = Py_BuildValue("(nOi)", i, g->handed ? g->handed : Py_None, g->lo_held);
            if (item == NULL)
                goto error;
            if (gout == NULL && (gout = PyList_New(0)) == NULL) {
                Py_DECREF(item);
                goto error;
            }
            if (PyList_Append(gout, item) < 0) {
                Py_DECREF(item);
                goto error;
            }
            Py_DECREF(item);
            Py_CLEAR(g->handed);
        }
    }
    if (vehicle_ready) {
        PyObject *fd = PyLong_FromLong(p->vfd);
        if (fd == NULL || PyList_Append(ready, fd) < 0) {
            Py_XDECREF(fd);
            goto error;
        }
        Py_DECREF(fd);
    }
    if (handed == NULL) {
        handed = Py_None;
        Py_INCREF(handed);
    }
    if (a.have_read)
        result = Py_BuildValue("(OOLdddLiO)", ready, handed, a.served, a.arrival_t, drained_t, a.last_read,
                               p->sink_errors, p->lo_held, gout ? gout : Py_None);
    else
        result = Py_BuildValue("(OOLddOLiO)", ready, handed, a.served, a.arrival_t, drained_t, Py_None,
                               p->sink_errors, p->lo_held, gout ? gout : Py_None);
    p->sink_errors = 0;
error:
    if (result == NULL) {
        /* an error: what was handed over in this run must not be lost (it would be in the counters' deltas too) */
        for (i = 0; i < p->ngcs; i++)
            Py_CLEAR(p->gcs[i].handed);
    }
    Py_XDECREF(gout);
    Py_XDECREF(ready);
    Py_XDECREF(handed);
    return result;
}

/* The datagrams kept from a read (none: None), as handed-over ones, for the Python path: the router's loop
 * stops running the plane. */
static PyObject *Plane_release(Plane *p, PyObject *unused) {
    PyObject *handed;
    (void)unused;
    if (!p->lo_held || p->lo_next >= p->lo_n) {
        p->lo_held = 0;
        Py_RETURN_NONE;
    }
    p->lo_held = 0;
    handed = hand(p, p->lo_next, p->lo_n);
    return handed;
}

/* The rest of the GCS reads kept, handed over: [(GCS link number, [datagram, ...]), ...] (the router stops running
 * the plane). */
static PyObject *Plane_release_gcs(Plane *p, PyObject *unused) {
    PyObject *out = PyList_New(0);
    Py_ssize_t k;
    (void)unused;
    if (out == NULL)
        return NULL;
    for (k = 0; k < p->ngcs; k++) {
        Gcs *g = &p->gcs[k];
        PyObject *h, *item;
        if (!g->lo_held)
            continue;
        g->lo_held = 0;
        if (g->lo_next >= g->lo_n)
            continue;
        h = hand_from(g->bufs, g->rmsg, g->raddr, 0, g->lo_next, g->lo_n);
        item = h ? Py_BuildValue("(nO)", k, h) : NULL;
        Py_XDECREF(h);
        if (item == NULL || PyList_Append(out, item) < 0) {
            Py_XDECREF(item);
            Py_DECREF(out);
            return NULL;
        }
        Py_DECREF(item);
    }
    return out;
}

static PyObject *Plane_gcs_served(Plane *p, PyObject *unused) {
    (void)unused;
    return PyLong_FromLongLong(p->gcs_served);
}

static int Plane_traverse(Plane *p, visitproc visit, void *arg) {
    Py_ssize_t i;
    for (i = 0; i < p->nslots; i++)
        Py_VISIT(p->slots[i]);
    for (i = 0; i < p->ndest; i++)
        Py_VISIT(p->dests[i].counters);
    for (i = 0; i < p->nsinks; i++)
        Py_VISIT(p->sinks[i]);
    for (i = 0; i < p->ngcs; i++) {
        Py_VISIT(p->gcs[i].link);
        Py_VISIT(p->gcs[i].counters);
        Py_VISIT(p->gcs[i].splitter);
        Py_VISIT(p->gcs[i].handed);
    }
    for (i = 0; i < p->nwatch; i++)
        Py_VISIT(p->watch_obj[i]);
    Py_VISIT(p->hooks_down);
    Py_VISIT(p->run_hooks);
    Py_VISIT(p->route_down);
    Py_VISIT(p->record_down);
    Py_VISIT(p->router);
    Py_VISIT(p->guard_failed);
    Py_VISIT(p->guard_rewrote);
    Py_VISIT(p->header_type);
    for (i = 0; i < 8; i++)
        Py_VISIT(p->header_fields[i]);
    if (p->has_vdest)
        Py_VISIT(p->vdest.counters);
    return 0;
}

static int Plane_clear(Plane *p) {
    Py_ssize_t i;
    for (i = 0; i < p->nslots; i++)
        Py_CLEAR(p->slots[i]);
    p->nslots = 0;
    for (i = 0; i < p->nsinks; i++)
        Py_CLEAR(p->sinks[i]);
    p->nsinks = 0;
    for (i = 0; i < p->ndest; i++)
        Py_CLEAR(p->dests[i].counters);
    for (i = 0; i < p->ngcs; i++) {
        Py_CLEAR(p->gcs[i].link);
        Py_CLEAR(p->gcs[i].counters);
        Py_CLEAR(p->gcs[i].splitter);
        Py_CLEAR(p->gcs[i].handed);
    }
    for (i = 0; i < p->nwatch; i++) {
        Py_CLEAR(p->watch_obj[i]);
        Py_CLEAR(p->watch_name[i]);
    }
    p->nwatch = 0;
    Py_CLEAR(p->hooks_down);
    Py_CLEAR(p->run_hooks);
    Py_CLEAR(p->route_down);
    Py_CLEAR(p->record_down);
    Py_CLEAR(p->router);
    Py_CLEAR(p->guard_failed);
    Py_CLEAR(p->guard_rewrote);
    Py_CLEAR(p->header_type);
    for (i = 0; i < 8; i++)
        Py_CLEAR(p->header_fields[i]);
    return 0;
}

static void Plane_dealloc(Plane *p) {
    PyObject_GC_UnTrack(p);
    Plane_clear(p);
    free_dests(p);
    if (p->has_vdest)
        free_dest(&p->vdest);
    {
        Py_ssize_t i;
        for (i = 0; i < MAX_GCS; i++)
            PyMem_Free(p->gcs[i].bufs);
    }
    PyMem_Free(p->bufs);
    if (p->epfd > 0)
        close(p->epfd);
    Py_TYPE(p)->tp_free((PyObject *)p);
}

static PyMethodDef Plane_methods[] = {
    {"set_vehicle_peer", (PyCFunction)Plane_set_vehicle_peer, METH_VARARGS,
     "set_vehicle_peer(addr or None, any_source, sysids: 32 bytes)"},
    {"set_table", (PyCFunction)Plane_set_table, METH_O, "set_table(table): the per-msgid records again"},
    {"set_dests", (PyCFunction)Plane_set_dests, METH_O, "set_dests([(fd, counters, [addr, ...]), ...])"},
    {"set_slots", (PyCFunction)Plane_set_slots, METH_O, "set_slots([LatestFrame, ...])"},
    {"set_sinks", (PyCFunction)Plane_set_sinks, METH_O, "set_sinks([record_batch, ...])"},
    {"set_vehicle_dest", (PyCFunction)Plane_set_vehicle_dest, METH_O,
     "set_vehicle_dest((fd, counters, [addr, ...], [sysids, ...], link sysids) or None)"},
    {"set_gcs", (PyCFunction)Plane_set_gcs, METH_O,
     "set_gcs([(link, splitter, multi, any_source, enabled, rate_hz, rate_burst), ...])"},
    {"set_down", (PyCFunction)Plane_set_down, METH_VARARGS,
     "set_down(table, hooks_down, run_hooks, route_down, record_down or None, router)"},
    {"set_header", (PyCFunction)Plane_set_header, METH_VARARGS, "set_header(FrameHeader, guard_failed, guard_rewrote)"},
    {"set_watch", (PyCFunction)Plane_set_watch, METH_O, "set_watch([(object, attribute, value), ...])"},
    {"gcs_served", (PyCFunction)Plane_gcs_served, METH_NOARGS, "gcs_served() -> GCS frames served in all"},
    {"release_gcs", (PyCFunction)Plane_release_gcs, METH_NOARGS,
     "release_gcs() -> [(GCS link number, [datagram, ...]), ...]: the rest of the GCS reads kept"},
    {"release", (PyCFunction)Plane_release, METH_NOARGS,
     "release() -> the datagrams kept from a read (as run() hands them over), or None"},
    {"run", (PyCFunction)Plane_run, METH_VARARGS,
     "run(timeout_s, extra_fds, serve, wall_offset, drained_t, vehicle_counters) -> "
     "(ready fds, handed-over datagrams or None, frames served, arrival_t, drained_t, last read time or None, "
     "sink errors, holding: datagrams of a read kept for the next run)"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject PlaneType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "gateway.mavlink._dataplane.Plane",
    .tp_doc = "The router's compiled data plane for a UDP vehicle link (see gateway/mavlink/_dataplane.c).",
    .tp_basicsize = sizeof(Plane),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Plane_init,
    .tp_dealloc = (destructor)Plane_dealloc,
    .tp_traverse = (traverseproc)Plane_traverse,
    .tp_clear = (inquiry)Plane_clear,
    .tp_methods = Plane_methods,
};

static PyObject *crc(PyObject *self, PyObject *args) {
    Py_buffer data;
    int extra = -1;
    unsigned c = 0xFFFF;
    Py_ssize_t i;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*|i", &data, &extra))
        return NULL;
    for (i = 0; i < data.len; i++)
        c = crc_accumulate(((unsigned char *)data.buf)[i], c);
    if (extra >= 0)
        c = crc_accumulate((unsigned char)extra, c);
    PyBuffer_Release(&data);
    return PyLong_FromUnsignedLong(c);
}

static PyMethodDef module_methods[] = {
    {"crc", crc, METH_VARARGS, "crc(data, crc_extra=-1): CRC-16/MCRF4XX as frames.x25_crc (a check of the C CRC)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef dataplane_module = {
    PyModuleDef_HEAD_INIT, "gateway.mavlink._dataplane",
    "The router's compiled data plane (the pure-Python router is the reference; see gateway.mavlink.dataplane).",
    -1, module_methods,
};

PyMODINIT_FUNC PyInit__dataplane(void) {
    PyObject *m;
#define INTERN(var, text) if ((var = PyUnicode_InternFromString(text)) == NULL) return NULL
    INTERN(s_frame, "frame");
    INTERN(s_t, "t");
    INTERN(s_count, "count");
    INTERN(s_sysid, "sysid");
    INTERN(s_compid, "compid");
    INTERN(s_trip, "trip");
    INTERN(s_current_peer, "current_peer");
    INTERN(s_last_rx, "last_rx");
    INTERN(s_arrival_t, "arrival_t");
    INTERN(s_unroutable, "unroutable");
    INTERN(s_frames, "frames");
    INTERN(s_guard_drops, "guard_drops");
    INTERN(s_tokens, "tokens");
    INTERN(s_token_t, "token_t");
    INTERN(s_rate_limited, "rate_limited");
    INTERN(s_bytes_in, "bytes_in");
    INTERN(s_frames_in, "frames_in");
    INTERN(s_unstamped, "unstamped");
    INTERN(s_frames_out, "frames_out");
    INTERN(s_bytes_out, "bytes_out");
    INTERN(s_dropped, "dropped");
    INTERN(s_no_peer, "no_peer");
    if (PyType_Ready(&PlaneType) < 0)
        return NULL;
    m = PyModule_Create(&dataplane_module);
    if (m == NULL)
        return NULL;
    Py_INCREF(&PlaneType);
    if (PyModule_AddObject(m, "Plane", (PyObject *)&PlaneType) < 0) {
        Py_DECREF(&PlaneType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}

#else
#error "the compiled data plane needs Linux (recvmmsg, sendmmsg); the pure-Python router runs elsewhere"
#endif
