/* The router's compiled data plane: the vehicle link's pass-through telemetry served without a Python call.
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
 * Plane.set_slots(slots): [LatestFrame]; their sysid/compid are read at each run().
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
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#if defined(__linux__)
#include <errno.h>
#include <math.h>
#include <unistd.h>
#include <sys/epoll.h>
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
} Dest;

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

static PyObject *s_frame, *s_t, *s_count, *s_sysid, *s_compid;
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

static void free_dests(Plane *p) {
    Py_ssize_t i;
    for (i = 0; i < p->ndest; i++) {
        Py_CLEAR(p->dests[i].counters);
        PyMem_Free(p->dests[i].peers);
    }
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

static PyObject *Plane_set_dests(Plane *p, PyObject *arg) {
    PyObject *seq = PySequence_Fast(arg, "dests: a sequence");
    Py_ssize_t n, i, j;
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
        Dest *d = &p->dests[i];
        PyObject *counters, *addrs, *aseq;
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(seq, i), "iOO", &d->fd, &counters, &addrs))
            goto fail;
        Py_INCREF(counters);
        d->counters = counters;
        p->ndest = i + 1;
        aseq = PySequence_Fast(addrs, "addresses: a sequence");
        if (aseq == NULL)
            goto fail;
        d->npeers = PySequence_Fast_GET_SIZE(aseq);
        d->peers = PyMem_Calloc(d->npeers ? (size_t)d->npeers : 1, sizeof(Addr));
        if (d->peers == NULL) {
            Py_DECREF(aseq);
            PyErr_NoMemory();
            goto fail;
        }
        for (j = 0; j < d->npeers; j++) {
            if (parse_addr(PySequence_Fast_GET_ITEM(aseq, j), &d->peers[j]) < 0) {
                Py_DECREF(aseq);
                goto fail;
            }
        }
        Py_DECREF(aseq);
    }
    Py_DECREF(seq);
    Py_RETURN_NONE;
fail:
    Py_DECREF(seq);
    free_dests(p);
    return NULL;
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
static void flush_sends(Plane *p) {
    Py_ssize_t k;
    for (k = 0; k < p->ndest; k++) {
        Dest *d = &p->dests[k];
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
        for (j = 0; j < d->npeers; j++) {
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
    }
}

/* Cut one datagram into frames as FrameSplitter(stream=False) would, and decide whether it can be served
 * here: every byte in a frame of a known id with a good CRC, no incompat flag but signing, every source
 * system one the peer has shown, no frame an observer must see, no non-zero target_system. Returns the
 * number of frames, or -1 (hand it to Python). */
static int split(Plane *p, const unsigned char *b, Py_ssize_t n) {
    Py_ssize_t i = 0;
    int nf = 0;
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
        rec = p->table + 4 * msgid;
        if (!rec[0] || rec[2] == 2)
            return -1;
        k = i + hl + plen;
        crc = 0xFFFF;
        for (q = i + 1; q < k; q++)
            crc = crc_accumulate(b[q], crc);
        crc = crc_accumulate(rec[1], crc);
        if (crc != (unsigned)(b[k] | (b[k + 1] << 8)))
            return -1;
        if (!(p->sysids[sysid >> 3] & (1u << (sysid & 7))))
            return -1;
        if (rec[2] == 0 && rec[3] && (Py_ssize_t)(rec[3] - 1) < plen && b[i + hl + rec[3] - 1])
            return -1;     /* targeted: the Python path routes it (_route_targeted) */
        p->fofs[nf] = i;
        p->flen[nf] = flen;
        p->fslot[nf] = (rec[2] == 1 && (int)sysid == p->slot_sys[rec[3]] && (int)compid == p->slot_comp[rec[3]])
                       ? rec[3] : -1;
        nf++;
        i += flen;
    }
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
    }
    return 0;
}

/* What one run() served, for the counters it adds to before it returns. */
typedef struct {
    long long bytes_in, frames_in, unstamped, served;
    double arrival_t, last_read;
    int have_read;
} Acc;

/* The datagrams [from, to) of the receive buffers as Python's handed-over list [(data, addr, wall or None)]. */
static PyObject *hand(Plane *p, int from, int to) {
    PyObject *handed = PyList_New(0);
    int d;
    if (handed == NULL)
        return NULL;
    for (d = from; d < to; d++) {
        PyObject *data, *addr, *st, *item;
        double wall = 0.0;
        int stamped = p->stamped ? stamp_of(&p->rmsg[d].msg_hdr, &wall) : 0;
        data = PyBytes_FromStringAndSize((const char *)p->bufs + (size_t)d * DGRAM_MAX, (Py_ssize_t)p->rmsg[d].msg_len);
        addr = addr_tuple(&p->raddr[d]);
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
        nf = (p->any_source || same_addr(&p->raddr[d], &p->vpeer)) ? split(p, b, n) : -1;
        if (nf > 0 && p->stamped && stamped) {
            t = wall - wall_offset;
            if (t < *drained_t - CLOCK_STEP_S || (t > now + CLOCK_STEP_S && t > monotonic_s() + CLOCK_STEP_S))
                nf = -1;         /* the wall clock was stepped: the Python path takes the offset again */
            else
                t = t < *drained_t ? *drained_t : (t > now ? now : t);
        } else {
            t = now;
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

static PyObject *Plane_run(Plane *p, PyObject *args) {
    double timeout, wall_offset, drained_t, deadline;
    int serve, vehicle_ready = 0;
    PyObject *extra, *vcounters, *eseq, *ready = NULL, *handed = NULL, *result = NULL;
    Py_ssize_t nextra, i;
    int efds[MAX_EXTRA];
    struct epoll_event evs[MAX_EXTRA + 1];
    Acc a = {0, 0, 0, 0, -1.0 / 0.0, -1.0, 0};
    if (!PyArg_ParseTuple(args, "dOpddO", &timeout, &extra, &serve, &wall_offset, &drained_t, &vcounters))
        return NULL;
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
    while (handed == NULL) {
        int r, any_extra = 0, vehicle_in = 0, nrecv, ms;
        double now, left;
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
            break;
        for (i = 0; i < r; i++) {
            PyObject *fd;
            if (evs[i].data.fd == p->vfd) {
                vehicle_in = 1;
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
            break;
    }
    /* the counters, as the Python path keeps them */
    if (add_counter(vcounters, s_bytes_in, a.bytes_in) < 0 || add_counter(vcounters, s_frames_in, a.frames_in) < 0
            || add_counter(vcounters, s_unstamped, a.unstamped) < 0)
        goto error;
    for (i = 0; i < p->ndest; i++) {
        Dest *d = &p->dests[i];
        if (add_counter(d->counters, s_frames_out, d->frames_out) < 0
                || add_counter(d->counters, s_bytes_out, d->bytes_out) < 0
                || add_counter(d->counters, s_dropped, d->dropped) < 0
                || add_counter(d->counters, s_no_peer, d->no_peer) < 0)
            goto error;
        d->frames_out = d->bytes_out = d->dropped = d->no_peer = 0;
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
        result = Py_BuildValue("(OOLdddLi)", ready, handed, a.served, a.arrival_t, drained_t, a.last_read,
                               p->sink_errors, p->lo_held);
    else
        result = Py_BuildValue("(OOLddOLi)", ready, handed, a.served, a.arrival_t, drained_t, Py_None,
                               p->sink_errors, p->lo_held);
    p->sink_errors = 0;
error:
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

static int Plane_traverse(Plane *p, visitproc visit, void *arg) {
    Py_ssize_t i;
    for (i = 0; i < p->nslots; i++)
        Py_VISIT(p->slots[i]);
    for (i = 0; i < p->ndest; i++)
        Py_VISIT(p->dests[i].counters);
    for (i = 0; i < p->nsinks; i++)
        Py_VISIT(p->sinks[i]);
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
    return 0;
}

static void Plane_dealloc(Plane *p) {
    PyObject_GC_UnTrack(p);
    Plane_clear(p);
    free_dests(p);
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
