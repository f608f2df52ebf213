// vpm relay: USB serial -> PPM on the transmitter's trainer port (Arduino Nano, ATmega328P).
// Frames from the PC set the channel pulse widths (relay_core.h); Timer1 walks the PPM
// schedule in its compare interrupt; neutral is held 100 ms after the last valid frame.
// An analog pressure sensor (e.g. MPXV7002DP on A0) is reported at 100 Hz in PRESSURE frames.
#include "relay_core.h"

const uint8_t PPM_PIN = 10;            // to the trainer port (through its jack)
const uint8_t PRESSURE_PIN = A0;
const float PA_PER_COUNT = 2000.0f / 409.6f;  // MPXV7002: ±2 kPa over 0.5–4.5 V
const uint32_t BAUD = 115200;

relay::Relay g_relay;
volatile uint16_t g_dur[2 * relay::MAX_CHANNELS + 2];
volatile bool g_level[2 * relay::MAX_CHANNELS + 2];
volatile uint8_t g_nseg = 0, g_seg = 0;
uint8_t g_seq = 0;

void build_schedule() {
  uint16_t dur[2 * relay::MAX_CHANNELS + 2];
  bool lev[2 * relay::MAX_CHANNELS + 2];
  uint8_t n = relay::ppm_schedule(g_relay.ppm, g_relay.ch, dur, lev);
  noInterrupts();
  for (uint8_t i = 0; i < n; ++i) { g_dur[i] = dur[i]; g_level[i] = lev[i]; }
  g_nseg = n;
  interrupts();
}

ISR(TIMER1_COMPA_vect) {  // 0.5 µs ticks (prescaler 8 at 16 MHz)
  digitalWrite(PPM_PIN, g_level[g_seg] ? HIGH : LOW);
  OCR1A = g_dur[g_seg] * 2;
  if (++g_seg >= g_nseg) g_seg = 0;
}

void send_frame(uint8_t type, const uint8_t* payload, uint8_t len) {
  uint8_t out[7 + relay::MAX_PAYLOAD];
  Serial.write(out, relay::encode(type, g_seq++, payload, len, out));
}

void setup() {
  pinMode(PPM_PIN, OUTPUT);
  digitalWrite(PPM_PIN, g_relay.ppm.inverted ? LOW : HIGH);
  build_schedule();
  TCCR1A = 0; TCCR1B = _BV(WGM12) | _BV(CS11); OCR1A = 1000; TIMSK1 = _BV(OCIE1A);
  Serial.begin(BAUD);
  Serial.println("READY vpm-relay 3");  // 2: takes CONFIG; 3: says so in STATUS
}

void loop() {
  static uint32_t last_report = 0, last_schedule = 0;
  static uint8_t readings = 0;  // STATUS after every 10th (millis() skips values: no % 100)
  uint32_t now = millis();
  while (Serial.available()) g_relay.on_byte((uint8_t)Serial.read(), now);
  g_relay.tick(now);
  if (now - last_schedule >= 5) { build_schedule(); last_schedule = now; }
  if (now - last_report >= 10) {
    last_report = now;
    int32_t mpa = (int32_t)((analogRead(PRESSURE_PIN) - 512) * PA_PER_COUNT * 1000.0f);
    send_frame(relay::T_PRESSURE, (const uint8_t*)&mpa, 4);
    uint8_t st[5] = {(uint8_t)(g_relay.parser.good & 0xFF), (uint8_t)(g_relay.parser.good >> 8),
                     (uint8_t)(g_relay.parser.bad & 0xFF), (uint8_t)(g_relay.parser.bad >> 8),
                     g_relay.status_flags(now)};
    if (++readings >= 10) { readings = 0; send_frame(relay::T_STATUS, st, 5); }
  }
}
