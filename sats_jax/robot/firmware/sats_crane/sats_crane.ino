// SATS crane firmware: protocol 1 over the board's serial port.
//
// This sketch owns the hardware only: the serial link, the servos, the magnet
// and (optionally) servo feedback.  Everything the protocol decides lives in
// protocol.h/.cpp, which also builds on the host for the tests.  Put the
// board behind any serial-to-TCP bridge (ser2net, socat, an ESP-Link) or an
// Ethernet/Wi-Fi shield forwarding the same bytes, and drive it with
// sats_jax.robot.client.CraneClient or `nc`:
//
//   $ socat -t 0 TCP-LISTEN:7341,bind=127.0.0.1,reuseaddr,fork,nodelay FILE:/dev/ttyACM0,b115200,raw,echo=0,hupcl=0
//     (bind=127.0.0.1: this machine only, leave it out to serve the LAN; why -t 0, nodelay and
//     hupcl=0: docs/own_crane.md)
//   $ nc 127.0.0.1 7341
//   1 HELLO 1
//   1 OK proto=1 dof=3 wd=3000 cam=0 name=sats-crane
//
// Board: an Uno, Nano or Mega 2560, with the Arduino AVR core alone (the servo pulses come from Timer1,
// pulses.h; no Servo library).  Build, size check and upload: the Makefile beside this folder
// (`make`, `make BOARD=mega`, `make flash PORT=/dev/ttyACM0`; docs/own_crane.md).  Measured with
// Debian's arduino-core-avr and gcc-avr 5.4 (`make`):
//   Uno (ATmega328P): 12450 B of flash (38 % of 32,256), 953 B of static RAM (47 % of 2,048);
//   the rest of the 2 KB is the stack.
// Calibrate the SATS_*_US tables to your servos: each axis maps its range
// (protocol.py AXIS_LIMITS) linearly onto [min_us, max_us].

#include <Arduino.h>

#include "protocol.h"
#include "pulses.h"

#define SATS_BAUD 115200
#define SATS_DOF 3                  // 4 with the gripper-turn servo fitted
#define SATS_WATCHDOG_MS 3000UL     // stop a motion after this long without a line; 0 = off
#define SATS_TOKEN ""               // shared token required in HELLO; "" = none
#define SATS_NAME "sats-crane"

// Servo pins and pulse ranges (microseconds at the low / high end of the axis).
const uint8_t kServoPin[sats::NUM_AXES] = {9, 10, 11, 6};      // x, z, hoist, turn
const int kMinUs[sats::NUM_AXES] = {1000, 1000, 1000, 600};
const int kMaxUs[sats::NUM_AXES] = {2000, 2000, 2000, 2400};
const int16_t kLow[sats::NUM_AXES] = {-450, -300, 0, -180};
const int16_t kHigh[sats::NUM_AXES] = {450, 300, sats::kHoistStrokeMm, 180};
const uint8_t kMagnetPin = 7;       // drives the magnet's MOSFET / relay

// Optional stall detection: servos with a feedback potentiometer on an analog
// pin.  An axis whose feedback stays more than kStallTolerance units from its
// command after a motion is latched stuck; later motions on it end in ERR STUCK.
#define SATS_FEEDBACK 0
#if SATS_FEEDBACK
const uint8_t kFeedbackPin[sats::NUM_AXES] = {A0, A1, A2, A3};
const int kFeedbackLow[sats::NUM_AXES] = {100, 100, 100, 100};    // ADC reading at kLow
const int kFeedbackHigh[sats::NUM_AXES] = {900, 900, 900, 900};   // ADC reading at kHigh
const int kStallTolerance = 20;
#endif

sats::Controller controller;
uint8_t stuck_mask = 0;
bool was_busy = false;

void emit_line(void*, const char* line) {
  Serial.print(line);
  Serial.print('\n');
}

// The axis value's pulse width: [kLow, kHigh] onto [kMinUs, kMaxUs], linearly.
uint16_t pulse_us(uint8_t a, int16_t value) {
  return static_cast<uint16_t>(map(value, kLow[a], kHigh[a], kMinUs[a], kMaxUs[a]));
}

void drive(const sats::Pose& pose) {
  for (uint8_t a = 0; a < SATS_DOF; ++a) {
    pulses::write_us(a, pulse_us(a, pose.p[a]));
  }
  digitalWrite(kMagnetPin, pose.mag ? HIGH : LOW);
}

#if SATS_FEEDBACK
void check_feedback(const sats::Pose& pose) {
  for (uint8_t a = 0; a < SATS_DOF; ++a) {
    long measured = map(analogRead(kFeedbackPin[a]), kFeedbackLow[a], kFeedbackHigh[a], kLow[a], kHigh[a]);
    if (labs(measured - pose.p[a]) > kStallTolerance) stuck_mask |= (1 << a);
  }
  controller.set_stuck(stuck_mask);
}
#endif

void setup() {
  Serial.begin(SATS_BAUD);
  pinMode(kMagnetPin, OUTPUT);
  digitalWrite(kMagnetPin, LOW);
  for (uint8_t a = 0; a < SATS_DOF; ++a) pulses::attach(a, kServoPin[a], pulse_us(a, 0));
  pulses::begin();
  sats::Config config;
  config.dof = SATS_DOF;
  config.watchdog_ms = SATS_WATCHDOG_MS;
  config.token = SATS_TOKEN;
  config.name = SATS_NAME;
  controller.begin(config, emit_line, 0);
  drive(controller.pose_at(millis()));
}

void loop() {
  uint32_t now = millis();
  // Bounded so a flood of bytes cannot starve the servo updates.
  for (uint8_t i = 0; i < 64 && Serial.available() > 0; ++i) {
    controller.feed(static_cast<uint8_t>(Serial.read()), now);
  }
  controller.tick(now);
  sats::Pose pose = controller.pose_at(now);
  drive(pose);
#if SATS_FEEDBACK
  bool busy = controller.busy();
  if (was_busy && !busy) check_feedback(pose);
  was_busy = busy;
#endif
}
