// SATS crane firmware: protocol 1 over the board's serial port.
//
// This sketch owns the hardware only: the serial link, the servos, the magnet
// and (optionally) servo feedback.  Everything the protocol decides lives in
// protocol.h/.cpp, which also builds on the host for the tests.  Put the
// board behind any serial-to-TCP bridge (ser2net, socat, an ESP-Link) or an
// Ethernet/Wi-Fi shield forwarding the same bytes, and drive it with
// sats_jax.robot.client.CraneClient or `nc`:
//
//   $ socat TCP-LISTEN:7341,reuseaddr,fork FILE:/dev/ttyACM0,b115200,raw,echo=0
//   $ nc 127.0.0.1 7341
//   1 HELLO 1
//   1 OK proto=1 dof=3 wd=3000 cam=0 name=sats-crane
//
// Board: any Arduino with the Servo library (Uno, Mega, Nano); about 1 KB RAM.
// Calibrate the SATS_*_US tables to your servos: each axis maps its range
// (protocol.py AXIS_LIMITS) linearly onto [min_us, max_us].

#include <Servo.h>

#include "protocol.h"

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
Servo servos[sats::NUM_AXES];
uint8_t stuck_mask = 0;
bool was_busy = false;

void emit_line(void*, const char* line) {
  Serial.print(line);
  Serial.print('\n');
}

void drive(const sats::Pose& pose) {
  for (uint8_t a = 0; a < SATS_DOF; ++a) {
    long us = map(pose.p[a], kLow[a], kHigh[a], kMinUs[a], kMaxUs[a]);
    servos[a].writeMicroseconds(static_cast<int>(us));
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
  for (uint8_t a = 0; a < SATS_DOF; ++a) servos[a].attach(kServoPin[a]);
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
