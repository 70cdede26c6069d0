/* edge_ttc_link.c: byte-at-a-time decoder for the edge-ttc wire protocol (C99, no malloc).
 *
 * Mirrors firmware_bridge/codec.py FrameDecoder check for check and counter for counter:
 * the host tests feed both the same byte streams and compare frames and counters.
 * All layout knowledge comes from the generated edge_ttc_link.h.
 */
#include "edge_ttc_link.h"

uint16_t etl_crc16_update(uint16_t crc, uint8_t byte) {
    /* CRC-16/CCITT-FALSE, MSB first, bit by bit: no table, so it fits the smallest MCU. */
    int i;
    crc ^= (uint16_t)((uint16_t)byte << 8);
    for (i = 0; i < 8; i++) {
        unsigned shifted = (unsigned)crc << 1;
        crc = (uint16_t)((crc & 0x8000u) ? (shifted ^ ETL_CRC_POLY) : shifted);
    }
    return crc;
}

uint16_t etl_crc16(const uint8_t *data, size_t len) {
    uint16_t crc = ETL_CRC_INIT;
    size_t i;
    for (i = 0; i < len; i++) {
        crc = etl_crc16_update(crc, data[i]);
    }
    return (uint16_t)(crc ^ ETL_CRC_XOROUT);
}

static void start_frame(etl_decoder *d) {
    d->len = 0;
    d->enc_len = 0;
    d->code = 0;
    d->left = 0;
    d->zero_pending = 0;
    d->discarding = 0;
    d->crc = ETL_CRC_INIT;
}

int etl_decoder_init(etl_decoder *d, uint8_t *buf, size_t cap) {
    if (d == NULL || buf == NULL || cap < ETL_MAX_PAYLOAD) {
        return -1;
    }
    d->buf = buf;
    d->cap = cap;
    d->peer = ETL_PEER_UNKNOWN;
    d->have_seq = 0;
    d->last_seq = 0;
    d->session = 0;
#define ETL_ZERO_(name) d->counters.name = 0;
    ETL_COUNTERS(ETL_ZERO_)
#undef ETL_ZERO_
    start_frame(d);
    return 0;
}

void etl_decoder_reset(etl_decoder *d) { start_frame(d); }

/* Append one decoded byte; the CRC runs two bytes behind so that, when the delimiter comes,
 * it covers everything but the trailing CRC field without a second pass. */
static void emit(etl_decoder *d, uint8_t b) {
    if (d->len >= 2) {
        d->crc = etl_crc16_update(d->crc, d->buf[d->len - 2]);
    }
    d->buf[d->len++] = b;
}

static etl_result accept_peer(etl_decoder *d, const etl_msg *m) {
    if (m->h.type == ETL_TYPE_HELLO) {
        const etl_hello *h = &m->u.hello;
        if (h->proto_version != ETL_PROTOCOL_VERSION || h->schema_hash != ETL_SCHEMA_HASH) {
            d->peer = ETL_PEER_MISMATCH;
            return ETL_ERR_PEER;
        }
        if (d->peer != ETL_PEER_OK || h->session != d->session) {
            d->have_seq = 0; /* a new sender session restarts its sequence numbers */
        }
        d->peer = ETL_PEER_OK;
        d->session = h->session;
        return ETL_FRAME;
    }
    return d->peer == ETL_PEER_MISMATCH ? ETL_ERR_PEER : ETL_FRAME;
}

static etl_result end_frame(etl_decoder *d, etl_msg *out) {
    size_t n = d->len;
    size_t want;
    uint16_t crc;
    if (d->left != 0) {
        d->counters.bad_cobs++;
        return ETL_ERR_COBS;
    }
    if (n < ETL_MIN_PAYLOAD) {
        d->counters.bad_length++;
        return ETL_ERR_LENGTH;
    }
    crc = (uint16_t)(d->crc ^ ETL_CRC_XOROUT);
    if (crc != etl_get_u16(d->buf + n - 2)) {
        d->counters.bad_crc++;
        return ETL_ERR_CRC;
    }
    if (d->buf[ETL_OFF_VERSION] != ETL_PROTOCOL_VERSION) {
        d->counters.bad_version++;
        return ETL_ERR_VERSION;
    }
    want = etl_payload_size(d->buf[ETL_OFF_TYPE]);
    if (want == 0) {
        d->counters.unknown_type++;
        return ETL_ERR_TYPE;
    }
    if (n != want) {
        d->counters.bad_length++;
        return ETL_ERR_LENGTH;
    }
    etl_unpack(d->buf, out);
    if (accept_peer(d, out) != ETL_FRAME) {
        d->counters.peer_mismatch++;
        return ETL_ERR_PEER;
    }
    if (d->have_seq) {
        d->counters.seq_lost += (uint16_t)(out->h.seq - d->last_seq - 1u);
    }
    d->have_seq = 1;
    d->last_seq = out->h.seq;
    d->counters.frames++;
    return ETL_FRAME;
}

etl_result etl_feed(etl_decoder *d, uint8_t byte, etl_msg *out) {
    etl_result st = ETL_NONE;
    if (byte == 0) {
        if (d->discarding) {
            st = ETL_NONE; /* the end of an overrun frame, already counted */
        } else if (d->enc_len > 0) {
            st = end_frame(d, out);
        }
        start_frame(d);
        return st;
    }
    if (d->discarding) {
        return ETL_NONE;
    }
    if (++d->enc_len > ETL_MAX_ENCODED || d->len >= d->cap) {
        d->counters.overrun++;
        d->discarding = 1;
        return ETL_ERR_OVERRUN;
    }
    if (d->left == 0) { /* a code byte: starts a block */
        if (d->zero_pending) {
            emit(d, 0);
        }
        d->code = byte;
        d->left = (uint8_t)(byte - 1u);
    } else {
        emit(d, byte);
        d->left--;
    }
    d->zero_pending = (uint8_t)(d->left == 0 && d->code != 0xFFu);
    return ETL_NONE;
}

const char *etl_result_name(etl_result r) {
    switch (r) {
    case ETL_NONE: return "none";
    case ETL_FRAME: return "frame";
    case ETL_ERR_COBS: return "bad_cobs";
    case ETL_ERR_LENGTH: return "bad_length";
    case ETL_ERR_CRC: return "bad_crc";
    case ETL_ERR_VERSION: return "bad_version";
    case ETL_ERR_TYPE: return "unknown_type";
    case ETL_ERR_OVERRUN: return "overrun";
    case ETL_ERR_PEER: return "peer_mismatch";
    }
    return "?";
}
