"""The C source of :mod:`ftsmc.io.chunk_builder`: a block's MCAP chunks of rows built whole.

``build_chunks`` writes, into one buffer, what :meth:`ftsmc.io.McapSink._write_rows` writes
for one or more chunks without events, end to end: for each, the Message records of its rows
(the encoder's template with the row's values, :class:`ftsmc.io.mcap_rows.RowEncoder`), after
the prefix of records where asked, compressed as an LZ4 frame (or stored), the Chunk record
around them and the MessageIndex record of each channel; beside them, each chunk's ChunkIndex
record for the summary. It also carries on the CRC-32 of the data section over the bytes it
wrote.

Why C: a chunk costs about 2 us a row in numpy and the ``mcap`` records, about half the native
loop's period. This function is one call for a block's chunks that holds no Python object, so
it runs on the sink's writer thread without the interpreter's lock while the loop goes on (one
call a chunk left the loop waiting for the writer's Python between chunks).

The values are copied byte for byte; the two quaternion components of ``/tf`` come in
computed by numpy (the Python encoder's own sin and cos), so the chunks are the Python path's.
LZ4 and CRC-32 are the system's ``liblz4`` and ``libz``, through function pointers.
"""

SOURCE = r"""
#include <stdint.h>
#include <stddef.h>
#include <math.h>

typedef size_t (*lz4f_bound_fn)(size_t n, const void *prefs);
typedef size_t (*lz4f_frame_fn)(void *dst, size_t cap, const void *src, size_t n,
                                const void *prefs);
typedef unsigned (*lz4f_is_error_fn)(size_t code);
typedef unsigned long (*crc32_fn)(unsigned long crc, const unsigned char *buf, unsigned len);

/* LZ4F_preferences_t of lz4frame.h (v1.8 and later), the frame python-lz4 writes by default:
   64 KiB linked blocks, no checksums, the content size stored, level 0. */
typedef struct {
    int block_size_id, block_mode, content_checksum, frame_type;
    unsigned long long content_size;
    unsigned dict_id;
    int block_checksum;
    int compression_level;
    unsigned auto_flush, favor_dec_speed, reserved[3];
} lz4_prefs;

typedef struct {
    /* the row: its template, and where each value goes */
    long n_fields, row_size;
    const uint8_t *row_template;
    long n_msgs;
    const long *seq_at;       /* each message: offset of its sequence field in the row */
    const long *record_at;    /* each message: offset of its record in the row */
    const long *channel;      /* each message: its channel id */
    long n_stamps;
    const long *stamp_at;     /* each header stamp (sec, nanosec) */
    long n_copies;
    const long *copy_to;      /* each float64 written: its offset in the row */
    const long *copy_from;    /* ... and its column in the rows */
    long tf, tf_x_at, x_col, qy_at, qw_at;
    /* the chunk */
    lz4f_bound_fn lz4_bound;  /* NULL: stored uncompressed */
    lz4f_frame_fn lz4_frame;
    lz4f_is_error_fn lz4_is_error;
    crc32_fn crc32;
    long chunk_crc;
    const uint8_t *compression;
    long compression_len;
} chunk_layout;

typedef struct {
    /* in: the rows of one or more chunks, end to end */
    const double *rows; long n;
    const double *qy, *qw;    /* the /tf quaternion of each row (numpy's) */
    long n_chunks;
    const long *chunk_end;    /* each chunk: the row after its last */
    const long *prefixed;     /* each chunk: whether the prefix goes before its rows */
    unsigned long seq0;       /* the first row's sequence number, mod 2^32 */
    long offset_ns;
    const uint8_t *prefix; long prefix_len;
    unsigned long long chunk_start;   /* the file offset the first chunk record goes to */
    unsigned long data_crc;
    uint8_t *data; long data_cap;     /* one chunk's uncompressed records */
    uint8_t *out; long out_cap;       /* the chunks and their message indexes */
    uint8_t *index; long index_cap;   /* the ChunkIndex records */
    long *index_len;                  /* each chunk: its ChunkIndex record's length */
    /* out */
    long out_len, t0, t1;
    long status;  /* 0 ok; 1 a row time below 0 (or not a time); 2 a buffer too small;
                     3 lz4 failed */
} chunk_job;

static uint8_t *put8(uint8_t *p, uint8_t v) { *p = v; return p + 1; }
static uint8_t *put16(uint8_t *p, uint16_t v) { __builtin_memcpy(p, &v, 2); return p + 2; }
static uint8_t *put32(uint8_t *p, uint32_t v) { __builtin_memcpy(p, &v, 4); return p + 4; }
static uint8_t *put64(uint8_t *p, uint64_t v) { __builtin_memcpy(p, &v, 8); return p + 8; }

/* the CRC-32 of n bytes, in pieces that fit an unsigned int */
static unsigned long crc_of(crc32_fn crc32, unsigned long crc, const uint8_t *p, size_t n) {
    while (n) {
        unsigned piece = n > 0x40000000u ? 0x40000000u : (unsigned)n;
        crc = crc32(crc, p, piece);
        p += piece;
        n -= piece;
    }
    return crc;
}

/* One chunk of the rows [first, end) at file offset J->chunk_start: its records to J->out at
   *out_at, its ChunkIndex to J->index at *index_at; 0 or a status. */
static long one_chunk(const chunk_layout *L, chunk_job *J, long first, long end, long c,
                      long *out_at, long *index_at) {
    const long n = end - first, R = L->row_size;
    const long P = J->prefixed[c] ? J->prefix_len : 0;
    const long data_len = P + n * R;
    if (data_len > J->data_cap) return 2;
    uint8_t *data = J->data;
    __builtin_memcpy(data, J->prefix, (size_t)P);
    long t0 = 0, t1 = 0;
    for (long i = 0; i < n; i++) {
        const long k = first + i;
        const double *row = J->rows + k * L->n_fields;
        double r = rint(row[0] * 1e9);
        /* what numpy's cast to int64 gives a negative number (or a NaN, or one past int64) */
        if (!(r >= 0.0 && r < 9223372036854775808.0)) return 1;
        int64_t t = (int64_t)r + J->offset_ns;
        if (i == 0 || t < t0) t0 = t;
        if (i == 0 || t > t1) t1 = t;
        uint8_t *out = data + P + i * R;
        __builtin_memcpy(out, L->row_template, (size_t)R);
        uint32_t seq = (uint32_t)(J->seq0 + (unsigned long)k);
        for (long m = 0; m < L->n_msgs; m++) {
            uint8_t *h = out + L->seq_at[m];
            h = put32(h, seq);
            h = put64(h, (uint64_t)t);
            put64(h, (uint64_t)t);
        }
        int32_t sec = (int32_t)(t / 1000000000);
        uint32_t nsec = (uint32_t)(t % 1000000000);
        for (long s = 0; s < L->n_stamps; s++) {
            uint8_t *h = out + L->stamp_at[s];
            h = put32(h, (uint32_t)sec);
            put32(h, nsec);
        }
        for (long x = 0; x < L->n_copies; x++)
            __builtin_memcpy(out + L->copy_to[x], row + L->copy_from[x], 8);
        if (L->tf) {
            __builtin_memcpy(out + L->tf_x_at, row + L->x_col, 8);
            __builtin_memcpy(out + L->qy_at, J->qy + k, 8);
            __builtin_memcpy(out + L->qw_at, J->qw + k, 8);
        }
    }
    if (c == 0 || t0 < J->t0) J->t0 = t0;
    if (c == 0 || t1 > J->t1) J->t1 = t1;

    /* the Chunk record's header, then its records, compressed or stored */
    const size_t D = (size_t)data_len;
    lz4_prefs prefs = {0};
    prefs.content_size = D;
    size_t bound = L->lz4_bound ? L->lz4_bound(D, &prefs) : D;
    const long head = 1 + 8 + 8 + 8 + 8 + 4 + 4 + L->compression_len + 8;
    const long index_bytes = L->n_msgs * (1 + 8 + 2 + 4 + 16 * n);
    if (*out_at + head + (long)bound + index_bytes > J->out_cap) return 2;
    uint8_t *const begin = J->out + *out_at;
    uint8_t *body = begin + head;
    size_t C;
    if (L->lz4_bound) {
        C = L->lz4_frame(body, bound, data, D, &prefs);
        if (L->lz4_is_error(C)) return 3;
    } else {
        __builtin_memcpy(body, data, D);
        C = D;
    }
    uint32_t crc = L->chunk_crc ? (uint32_t)crc_of(L->crc32, 0, data, D) : 0;
    const long body_len = 8 + 8 + 8 + 4 + 4 + L->compression_len + 8 + (long)C;
    uint8_t *p = begin;
    p = put8(p, 0x06);  /* Chunk */
    p = put64(p, (uint64_t)body_len);
    p = put64(p, (uint64_t)t0);
    p = put64(p, (uint64_t)t1);
    p = put64(p, (uint64_t)D);
    p = put32(p, crc);
    p = put32(p, (uint32_t)L->compression_len);
    __builtin_memcpy(p, L->compression, (size_t)L->compression_len);
    p += L->compression_len;
    p = put64(p, (uint64_t)C);
    p += C;
    const long chunk_len = 9 + body_len;

    /* the ChunkIndex, and a MessageIndex record a channel: (log time, offset in the
       records) of each row */
    const long index_cap = 1 + 8 + 4 * 8 + 4 + L->n_msgs * 10 + 8 + 4 + L->compression_len + 16;
    if (*index_at + index_cap > J->index_cap) return 2;
    uint8_t *const q0 = J->index + *index_at;
    uint8_t *q = q0;
    q = put8(q, 0x08);  /* ChunkIndex */
    uint8_t *q_len = q;
    q += 8;
    q = put64(q, (uint64_t)t0);
    q = put64(q, (uint64_t)t1);
    q = put64(q, J->chunk_start);
    q = put64(q, (uint64_t)chunk_len);
    q = put32(q, (uint32_t)(n ? L->n_msgs * 10 : 0));
    unsigned long long at = J->chunk_start + (unsigned long long)chunk_len;
    for (long m = 0; m < L->n_msgs && n; m++) {
        q = put16(q, (uint16_t)L->channel[m]);
        q = put64(q, at);
        p = put8(p, 0x07);  /* MessageIndex */
        p = put64(p, (uint64_t)(2 + 4 + 16 * n));
        p = put16(p, (uint16_t)L->channel[m]);
        p = put32(p, (uint32_t)(16 * n));
        for (long i = 0; i < n; i++) {
            int64_t t;
            __builtin_memcpy(&t, data + P + i * R + L->seq_at[m] + 4, 8);
            p = put64(p, (uint64_t)t);
            p = put64(p, (uint64_t)(P + i * R + L->record_at[m]));
        }
        at += 1 + 8 + 2 + 4 + 16 * (unsigned long long)n;
    }
    q = put64(q, (uint64_t)(at - J->chunk_start - (unsigned long long)chunk_len));
    q = put32(q, (uint32_t)L->compression_len);
    __builtin_memcpy(q, L->compression, (size_t)L->compression_len);
    q += L->compression_len;
    q = put64(q, (uint64_t)C);
    q = put64(q, (uint64_t)D);
    put64(q_len, (uint64_t)(q - q_len - 8));
    J->index_len[c] = q - q0;
    *index_at += q - q0;
    J->data_crc = crc_of(L->crc32, J->data_crc, begin, (size_t)(p - begin));
    J->chunk_start += (unsigned long long)(p - begin);
    *out_at += p - begin;
    return 0;
}

long build_chunks(const chunk_layout *L, chunk_job *J) {
    long out_at = 0, index_at = 0, first = 0;
    J->status = 0;
    for (long c = 0; c < J->n_chunks; c++) {
        long status = one_chunk(L, J, first, J->chunk_end[c], c, &out_at, &index_at);
        if (status) { J->status = status; return status; }
        first = J->chunk_end[c];
    }
    J->out_len = out_at;
    return 0;
}
"""
