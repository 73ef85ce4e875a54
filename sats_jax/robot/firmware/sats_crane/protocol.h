// SATS crane firmware: the protocol-1 parser and controller state machine.
//
// Plain C++ (no Arduino headers, no heap, no STL) so that the same file runs
// on the board and in a host build under g++ (firmware/host_driver.cpp), where
// tests/test_robot_firmware.py compares every reply with the Python twin
// (sats_jax/robot/controller.py).  The wire protocol is PROTOCOL.md in
// sats_jax/robot/; the numbers below are protocol.py's.
//
// The sketch owns the hardware: it feeds received bytes to Controller::feed,
// calls Controller::tick every loop, and drives the servos and the magnet from
// Controller::pose_at.  Time is milliseconds (millis()), wrap-safe.

#ifndef SATS_CRANE_PROTOCOL_H_
#define SATS_CRANE_PROTOCOL_H_

#include <stddef.h>
#include <stdint.h>

namespace sats {

const uint8_t kProtocolVersion = 1;
const uint16_t kMaxLine = 128;        // request bytes without "\n" / "\r\n"
const uint8_t kMaxTokens = 8;         // seq + command + 6 arguments
const uint8_t kMaxAuthToken = 32;
const int32_t kTauMin = 100, kTauMax = 10000, kTauDefault = 1000;
const int16_t kStepMm = 25, kTurnDeg = 90, kHoistStrokeMm = 150;
const uint8_t kDownEndPct = 45, kUpStartPct = 55;  // G/D stroke phases
const uint8_t kCacheSize = 16;        // remembered requests (idempotent retries)

enum Axis { AX_X = 0, AX_Z, AX_H, AX_R, NUM_AXES };

// Reason codes of ERR replies, in protocol.py's order (E_NONE prints NONE).
enum Error {
  E_NONE = 0, E_SYNTAX, E_TOOLONG, E_BADCHAR, E_UNKNOWN, E_AUTH, E_ARGS, E_RANGE, E_VERSION,
  E_UNSUPPORTED, E_SEQ, E_BUSY, E_STUCK, E_STOPPED, E_WATCHDOG, E_NOFRAME, E_BACKEND
};

enum Command {
  C_HELLO = 0, C_SERVO, C_MAG, C_HOME, C_STATUS, C_STOP, C_PING, C_FRAME,
  C_G, C_F, C_B, C_L, C_R, C_D, C_P, C_N, NUM_COMMANDS
};

struct Pose {
  int16_t p[NUM_AXES];  // x, z (mm), h (mm lowered), r (degrees)
  uint8_t mag, held;
};

struct Config {
  uint8_t dof;            // 3: P/N and SERVO r are UNSUPPORTED; 4: with the gripper turn
  uint32_t watchdog_ms;   // stop a motion after this long without a line; 0 = off
  const char* token;      // shared token required in HELLO; "" = none
  const char* name;       // reported in HELLO (no spaces, <= 16 characters)
};

// Receives each reply line, without its newline.
typedef void (*EmitFn)(void* user, const char* line);

class Controller {
 public:
  void begin(const Config& config, EmitFn emit, void* user);
  // One received byte; a complete line is answered at once.
  void feed(uint8_t byte, uint32_t now);
  // Ends a motion whose time is up, or trips the watchdog.
  void tick(uint32_t now);
  // Where the crane should be now (what the sketch writes to the servos).
  Pose pose_at(uint32_t now) const;
  bool busy() const { return motion_.active; }
  // Servos (bit per Axis) that do not move: motions on them end in ERR STUCK.
  void set_stuck(uint8_t axis_mask) { stuck_mask_ = axis_mask; }

 private:
  struct Entry {          // one remembered request and, once known, its outcome (20 bytes on the AVR)
    uint32_t seq;
    int16_t a0, a1;       // the request's arguments (range-checked before they are stored)
    uint16_t used : 1, cmd : 4, state : 2, code : 5, axis : 2, clamped : 1, noop : 1;
    Pose pose;            // state: 0 running, 1 DONE, 2 ERR (code), 3 OK (MAG)
  };
  struct Motion {
    bool active, has_via, switch_mag, clamped;
    int8_t stuck;         // axis that is stuck, or -1
    uint32_t seq, start, dur;
    int16_t via;
    uint8_t entry;
    Pose from, to;
  };

  void line_end(uint32_t now);
  void handle(const char* s, size_t n, uint32_t now);
  void err(const char* seq, Error code);
  void emit_state_line(uint32_t seq, uint8_t kind, const Entry& e);
  bool replayed(const char* seq_text, uint32_t seq, uint8_t cmd, int32_t a0, int32_t a1, uint32_t now);
  void start(const char* seq_text, uint32_t seq, uint8_t cmd, int32_t a0, int32_t a1, Pose to, bool has_via,
             uint32_t dur, bool clamped, uint32_t now);
  void complete();
  void abort_motion(uint32_t now, Error code);
  Pose interp(uint32_t el) const;
  void status(const char* seq, uint32_t now);

  Config config_;
  EmitFn emit_;
  void* user_;
  char buf_[kMaxLine + 1];
  uint16_t len_;
  bool overflow_, authed_;
  uint8_t stuck_mask_, next_entry_;
  Error last_err_;
  uint32_t last_rx_;
  Pose pose_;
  Motion motion_;
  Entry cache_[kCacheSize];
  char out_[96];         // the longest reply (STATUS with a 9-digit seq) is 75 characters
};

}  // namespace sats

#endif  // SATS_CRANE_PROTOCOL_H_
