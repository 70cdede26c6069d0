// alert_controller.ino: an Arduino-style robot controller that acts on edge-ttc ALERT frames.
//
// Copy (or symlink) ../../c/edge_ttc_link.h and ../../c/edge_ttc_link.c into this folder; the
// Arduino IDE compiles every .c beside the sketch. The decoder is byte-at-a-time, needs
// ETL_MAX_PAYLOAD bytes of RAM for its buffer, no malloc and no floating point.
//
// Policy (an example; the robot's own safety logic decides):
//   * act only after a HELLO with our schema hash (dec.peer == ETL_PEER_OK): a controller built
//     against another protocol layout must not act on frames it would misread;
//   * brace when an ALERT is flagged IMMINENT, or tau <= BRACE_TAU_100US with confident bins;
//   * fall back to the safe state when no frame has arrived for LINK_TIMEOUT_MS.
#include "edge_ttc_link.h"

static const int BRACE_PIN = 13;             // drives the "brace/dodge" output (LED on most boards)
static const int LINK_OK_PIN = 12;           // high while the edge computer is heard
static const uint16_t BRACE_TAU_100US = 300; // 30 ms
static const uint8_t MIN_CONF = 128;         // 0.5
static const unsigned long LINK_TIMEOUT_MS = 200;
static const unsigned long BRACE_HOLD_MS = 100;

static uint8_t payload[ETL_MAX_PAYLOAD];
static etl_decoder dec;
static etl_msg msg;
static unsigned long last_frame_ms = 0;
static unsigned long brace_until_ms = 0;
static bool heard = false;

// Where the object will hit, for the motion planner: bins, plus the point in mm.
static uint8_t hit_r_bin = 0, hit_theta_bin = 0;
static int16_t hit_x_mm = 0, hit_y_mm = 0;

static bool should_brace(const etl_alert *a) {
    if (a->flags & ETL_FLAG_OBJECT_LOST) {
        return false;
    }
    if (a->flags & ETL_FLAG_IMMINENT) {
        return true;
    }
    return a->tau_100us <= BRACE_TAU_100US && a->r_conf >= MIN_CONF && a->theta_conf >= MIN_CONF;
}

static void on_alert(const etl_alert *a, unsigned long now) {
    if (dec.peer != ETL_PEER_OK) {
        return; // not (yet) sure we read this sender's layout right
    }
    if (should_brace(a)) {
        hit_r_bin = a->r_bin;
        hit_theta_bin = a->theta_bin;
        hit_x_mm = a->impact_x_mm;
        hit_y_mm = a->impact_y_mm;
        brace_until_ms = now + BRACE_HOLD_MS;
        digitalWrite(BRACE_PIN, HIGH);
    }
}

void setup() {
    pinMode(BRACE_PIN, OUTPUT);
    pinMode(LINK_OK_PIN, OUTPUT);
    digitalWrite(BRACE_PIN, LOW);
    digitalWrite(LINK_OK_PIN, LOW);
    etl_decoder_init(&dec, payload, sizeof payload);
    Serial.begin(921600);
}

void loop() {
    unsigned long now = millis();
    while (Serial.available() > 0) {
        int c = Serial.read();
        if (c < 0) {
            break;
        }
        if (etl_feed(&dec, (uint8_t)c, &msg) == ETL_FRAME) {
            last_frame_ms = now;
            heard = true;
            if (msg.h.type == ETL_TYPE_ALERT) {
                on_alert(&msg.u.alert, now);
            }
        }
    }
    bool link_ok = heard && (now - last_frame_ms) <= LINK_TIMEOUT_MS && dec.peer == ETL_PEER_OK;
    digitalWrite(LINK_OK_PIN, link_ok ? HIGH : LOW);
    if (brace_until_ms != 0 && (long)(now - brace_until_ms) >= 0) {
        brace_until_ms = 0;
        digitalWrite(BRACE_PIN, LOW);
    }
}
