// SATS crane firmware: the protocol-1 parser and controller state machine (see protocol.h).
//
// Mirrors sats_jax/robot/controller.py line for line in its order of checks:
// TOOLONG, BADCHAR, SYNTAX, UNKNOWN, AUTH, ARGS, RANGE, VERSION/AUTH (HELLO),
// UNSUPPORTED, the idempotency cache (replay or SEQ), BUSY.

#include "protocol.h"

#include <stdio.h>
#include <string.h>

// On the AVR, constant strings would be copied into the 2 KB of RAM at start-up: the names and the
// format strings live in flash instead (PROGMEM, read with pgm_read_byte and snprintf_P).  On the host
// the same calls are the plain ones.
#if defined(__AVR__)
#include <avr/pgmspace.h>
#define SATS_FMT(s) PSTR(s)
#else
#define PROGMEM
#define SATS_FMT(s) (s)
#define snprintf_P snprintf
#define pgm_read_byte(p) (*reinterpret_cast<const uint8_t*>(p))
#endif

namespace sats {
namespace {

// Names in Error's and Command's order, one space between (in flash).
const char kErrorNames[] PROGMEM =
    "NONE SYNTAX TOOLONG BADCHAR UNKNOWN AUTH ARGS RANGE VERSION UNSUPPORTED SEQ BUSY STUCK STOPPED WATCHDOG "
    "NOFRAME BACKEND";
const char kCommandNames[] PROGMEM = "HELLO SERVO MAG HOME STATUS STOP PING FRAME G F B L R D P N";
const uint8_t kMaxName = 12;  // UNSUPPORTED and its terminator

// The i-th name of a flash list, copied into `dst` (kMaxName bytes).
const char* name_at(const char* names, uint8_t i, char* dst) {
  const char* p = names;
  for (; i > 0; ++p) {
    char c = static_cast<char>(pgm_read_byte(p));
    if (c == 0) break;
    if (c == ' ') --i;
  }
  uint8_t n = 0;
  for (char c; n + 1 < kMaxName && (c = static_cast<char>(pgm_read_byte(p))) != 0 && c != ' '; ++p) dst[n++] = c;
  dst[n] = 0;
  return dst;
}
const uint8_t kMinArgs[NUM_COMMANDS] = {1, 2, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0};
const uint8_t kMaxArgs[NUM_COMMANDS] = {2, 2, 1, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1};
const char kAxisLetters[NUM_AXES + 1] = "xzhr";  // 5 bytes: left in RAM
const int16_t kLimitLo[NUM_AXES] = {-450, -300, 0, -180};
const int16_t kLimitHi[NUM_AXES] = {450, 300, kHoistStrokeMm, 180};
const int32_t kSpeed[NUM_AXES] = {250, 250, 300, 180};  // units per second (SERVO, HOME)

struct Token {
  const char* s;
  uint8_t n;
};

bool is_digit(char c) { return c >= '0' && c <= '9'; }
char to_upper(char c) { return (c >= 'a' && c <= 'z') ? static_cast<char>(c - 'a' + 'A') : c; }
char to_lower(char c) { return (c >= 'A' && c <= 'Z') ? static_cast<char>(c - 'A' + 'a') : c; }
int32_t abs32(int32_t v) { return v < 0 ? -v : v; }

// "0" or 1-9 digits without a leading zero.
bool is_seq(const char* s, size_t n) {
  if (n == 0 || n > 9 || (s[0] == '0' && n > 1)) return false;
  for (size_t i = 0; i < n; ++i) {
    if (!is_digit(s[i])) return false;
  }
  return true;
}

// The sequence number opening a line that failed before tokenising, or "-".
void leading_seq(const char* s, size_t n, bool need_space, char* out) {
  size_t i = 0;
  while (i < n && s[i] == ' ') ++i;
  size_t start = i;
  while (i < n && is_digit(s[i])) ++i;
  bool ok = is_seq(s + start, i - start) && (i < n ? s[i] == ' ' : !need_space);
  if (ok) {
    memcpy(out, s + start, i - start);
    out[i - start] = 0;
  } else {
    out[0] = '-';
    out[1] = 0;
  }
}

// -?[0-9]{1,6}
bool parse_int(const Token& t, int32_t* value) {
  size_t i = (t.n > 0 && t.s[0] == '-') ? 1 : 0;
  if (t.n - i < 1 || t.n - i > 6) return false;
  int32_t v = 0;
  for (size_t k = i; k < t.n; ++k) {
    if (!is_digit(t.s[k])) return false;
    v = v * 10 + (t.s[k] - '0');
  }
  *value = i ? -v : v;
  return true;
}

bool token_is(const Token& t, const char* word) {
  size_t n = strlen(word);
  if (t.n != n) return false;
  for (size_t i = 0; i < n; ++i) {
    if (to_upper(t.s[i]) != word[i]) return false;
  }
  return true;
}

bool same_pose(const Pose& a, const Pose& b) {
  for (int i = 0; i < NUM_AXES; ++i) {
    if (a.p[i] != b.p[i]) return false;
  }
  return a.mag == b.mag && a.held == b.held;
}

int format_state(char* dst, size_t cap, const Pose& p) {
  return snprintf_P(dst, cap, SATS_FMT("x=%d z=%d h=%d r=%d mag=%d held=%d"), static_cast<int>(p.p[AX_X]),
                  static_cast<int>(p.p[AX_Z]), static_cast<int>(p.p[AX_H]), static_cast<int>(p.p[AX_R]),
                  static_cast<int>(p.mag), static_cast<int>(p.held));
}

}  // namespace

void Controller::begin(const Config& config, EmitFn emit, void* user) {
  config_ = config;
  emit_ = emit;
  user_ = user;
  len_ = 0;
  overflow_ = false;
  authed_ = config.token == 0 || config.token[0] == 0;
  stuck_mask_ = 0;
  next_entry_ = 0;
  last_err_ = E_NONE;
  last_rx_ = 0;
  memset(&pose_, 0, sizeof(pose_));
  memset(&motion_, 0, sizeof(motion_));
  memset(cache_, 0, sizeof(cache_));
}

void Controller::feed(uint8_t byte, uint32_t now) {
  if (byte == '\n') {
    line_end(now);
    len_ = 0;
    overflow_ = false;
    return;
  }
  if (len_ < kMaxLine + 1) {
    buf_[len_++] = static_cast<char>(byte);
  } else {
    overflow_ = true;
  }
}

void Controller::line_end(uint32_t now) {
  last_rx_ = now;
  tick(now);  // a motion due by now is over before the line is read
  size_t n = len_;
  if (!overflow_ && n > 0 && buf_[n - 1] == '\r') --n;
  if (overflow_ || n > kMaxLine) {
    char seq[12];
    leading_seq(buf_, kMaxLine, true, seq);
    err(seq, E_TOOLONG);
    return;
  }
  handle(buf_, n, now);
}

void Controller::err(const char* seq, Error code) {
  last_err_ = code;
  char name[kMaxName];
  snprintf_P(out_, sizeof(out_), SATS_FMT("%s ERR %s"), seq, name_at(kErrorNames, code, name));
  emit_(user_, out_);
}

void Controller::handle(const char* s, size_t n, uint32_t now) {
  char seqt[12];
  for (size_t i = 0; i < n; ++i) {
    uint8_t c = static_cast<uint8_t>(s[i]);
    if (c < 0x20 || c > 0x7e) {
      leading_seq(s, n, false, seqt);
      err(seqt, E_BADCHAR);
      return;
    }
  }
  Token tok[kMaxTokens];
  uint8_t ntok = 0;
  bool too_many = false;
  for (size_t i = 0; i < n;) {
    while (i < n && s[i] == ' ') ++i;
    if (i >= n) break;
    size_t start = i;
    while (i < n && s[i] != ' ') ++i;
    if (ntok < kMaxTokens) {
      tok[ntok].s = s + start;
      tok[ntok].n = static_cast<uint8_t>(i - start);
      ++ntok;
    } else {
      too_many = true;
    }
  }
  if (ntok == 0 || !is_seq(tok[0].s, tok[0].n)) return err("-", E_SYNTAX);
  memcpy(seqt, tok[0].s, tok[0].n);
  seqt[tok[0].n] = 0;
  uint32_t seq = 0;
  for (const char* d = seqt; *d; ++d) seq = seq * 10 + static_cast<uint32_t>(*d - '0');
  if (ntok == 1) return err(seqt, E_SYNTAX);
  int cmd = -1;
  char name[kMaxName];
  for (int c = 0; c < NUM_COMMANDS && cmd < 0; ++c) {
    if (token_is(tok[1], name_at(kCommandNames, static_cast<uint8_t>(c), name))) cmd = c;
  }
  if (cmd < 0) return err(seqt, E_UNKNOWN);
  if (!authed_ && cmd != C_HELLO) return err(seqt, E_AUTH);
  uint8_t nargs = ntok - 2;
  if (too_many || nargs < kMinArgs[cmd] || nargs > kMaxArgs[cmd]) return err(seqt, E_ARGS);
  const Token* args = tok + 2;

  switch (cmd) {
    case C_HELLO: {
      int32_t version = 0;
      bool has_token = nargs > 1;
      if (!parse_int(args[0], &version) || (has_token && args[1].n > kMaxAuthToken)) return err(seqt, E_ARGS);
      if (version != kProtocolVersion) {
        last_err_ = E_VERSION;
        snprintf_P(out_, sizeof(out_), SATS_FMT("%s ERR VERSION proto=%d"), seqt, static_cast<int>(kProtocolVersion));
        return emit_(user_, out_);
      }
      if (config_.token && config_.token[0]) {
        authed_ = has_token && strlen(config_.token) == args[1].n && memcmp(config_.token, args[1].s, args[1].n) == 0;
        if (!authed_) return err(seqt, E_AUTH);
      }
      snprintf_P(out_, sizeof(out_), SATS_FMT("%s OK proto=%d dof=%d wd=%lu cam=0 name=%s"), seqt,
               static_cast<int>(kProtocolVersion), static_cast<int>(config_.dof),
               static_cast<unsigned long>(config_.watchdog_ms), config_.name);
      return emit_(user_, out_);
    }
    case C_SERVO: {
      int axis = -1;
      int32_t value = 0;
      if (args[0].n == 1) {
        for (int a = 0; a < NUM_AXES; ++a) {
          if (to_lower(args[0].s[0]) == kAxisLetters[a]) axis = a;
        }
      }
      if (axis < 0 || !parse_int(args[1], &value)) return err(seqt, E_ARGS);
      if (value < kLimitLo[axis] || value > kLimitHi[axis]) return err(seqt, E_RANGE);
      if (axis == AX_R && config_.dof == 3) return err(seqt, E_UNSUPPORTED);
      if (replayed(seqt, seq, C_SERVO, axis, value, now)) return;
      if (motion_.active) return err(seqt, E_BUSY);
      Pose to = pose_;
      to.p[axis] = static_cast<int16_t>(value);
      uint32_t dur = static_cast<uint32_t>(abs32(value - pose_.p[axis]) * 1000 / kSpeed[axis]);
      return start(seqt, seq, C_SERVO, axis, value, to, false, dur, false, now);
    }
    case C_MAG: {
      int32_t value = 0;
      if (!parse_int(args[0], &value)) return err(seqt, E_ARGS);
      if (value != 0 && value != 1) return err(seqt, E_RANGE);
      if (replayed(seqt, seq, C_MAG, value, 0, now)) return;
      if (motion_.active) return err(seqt, E_BUSY);
      pose_.mag = pose_.held = static_cast<uint8_t>(value);
      Entry& e = cache_[next_entry_];
      next_entry_ = static_cast<uint8_t>((next_entry_ + 1) % kCacheSize);
      memset(&e, 0, sizeof(e));
      e.seq = seq;
      e.used = 1;
      e.cmd = C_MAG;
      e.a0 = value;
      e.state = 3;
      e.pose = pose_;
      return emit_state_line(seq, 0, e);
    }
    case C_HOME: {
      if (replayed(seqt, seq, C_HOME, 0, 0, now)) return;
      if (motion_.active) return err(seqt, E_BUSY);
      uint32_t dur = 0;
      Pose to;
      memset(&to, 0, sizeof(to));
      for (int a = 0; a < NUM_AXES; ++a) {
        uint32_t d = static_cast<uint32_t>(abs32(pose_.p[a]) * 1000 / kSpeed[a]);
        if (d > dur) dur = d;
      }
      return start(seqt, seq, C_HOME, 0, 0, to, false, dur, false, now);
    }
    case C_STATUS:
      return status(seqt, now);
    case C_STOP:
      if (motion_.active) abort_motion(now, E_STOPPED);
      return status(seqt, now);
    case C_PING:
      snprintf_P(out_, sizeof(out_), SATS_FMT("%s OK"), seqt);
      return emit_(user_, out_);
    case C_FRAME:
      if (nargs && !token_is(args[0], "PNG") && !token_is(args[0], "RGB")) return err(seqt, E_ARGS);
      return err(seqt, E_NOFRAME);  // no camera on the board
    default: {  // the eight actions
      int32_t tau = kTauDefault;
      if (nargs) {
        if (!parse_int(args[0], &tau)) return err(seqt, E_ARGS);
        if (tau < kTauMin || tau > kTauMax) return err(seqt, E_RANGE);
      }
      if ((cmd == C_P || cmd == C_N) && config_.dof == 3) return err(seqt, E_UNSUPPORTED);
      if (replayed(seqt, seq, static_cast<uint8_t>(cmd), tau, 0, now)) return;
      if (motion_.active) return err(seqt, E_BUSY);
      Pose to = pose_;
      bool clamped = false, via = false;
      int axis = -1, delta = 0;
      switch (cmd) {
        case C_F: axis = AX_Z; delta = -kStepMm; break;
        case C_B: axis = AX_Z; delta = kStepMm; break;
        case C_L: axis = AX_X; delta = -kStepMm; break;
        case C_R: axis = AX_X; delta = kStepMm; break;
        case C_P: axis = AX_R; delta = kTurnDeg; break;
        case C_N: axis = AX_R; delta = -kTurnDeg; break;
        default: break;
      }
      if (axis >= 0) {
        int32_t want = pose_.p[axis] + delta;
        int32_t got = want < kLimitLo[axis] ? kLimitLo[axis] : want > kLimitHi[axis] ? kLimitHi[axis] : want;
        to.p[axis] = static_cast<int16_t>(got);
        clamped = got != want;
      } else if (cmd == C_G && !pose_.mag) {  // G while the magnet is on is a no-op
        to.p[AX_H] = 0;
        to.mag = to.held = 1;
        via = true;
      } else if (cmd == C_D && pose_.mag) {  // D with the magnet off is a no-op
        to.p[AX_H] = 0;
        to.mag = to.held = 0;
        via = true;
      }
      return start(seqt, seq, static_cast<uint8_t>(cmd), tau, 0, to, via, static_cast<uint32_t>(tau), clamped, now);
    }
  }
}

void Controller::emit_state_line(uint32_t seq, uint8_t kind, const Entry& e) {
  // kind: 0 OK, 1 DONE, 2 ERR (e.state's names)
  static const char kKinds[] PROGMEM = "OK DONE ERR";
  char name[kMaxName];
  int n = snprintf_P(out_, sizeof(out_), SATS_FMT("%lu %s "), static_cast<unsigned long>(seq),
                     name_at(kKinds, kind, name));
  if (e.state == 3) {
    snprintf_P(out_ + n, sizeof(out_) - n, SATS_FMT("mag=%d held=%d"), static_cast<int>(e.pose.mag),
               static_cast<int>(e.pose.held));
  } else {
    if (e.state == 2) {
      n += snprintf_P(out_ + n, sizeof(out_) - n, SATS_FMT("%s "), name_at(kErrorNames, e.code, name));
      if (e.code == E_STUCK) n += snprintf_P(out_ + n, sizeof(out_) - n, SATS_FMT("axis=%c "), kAxisLetters[e.axis]);
    }
    n += format_state(out_ + n, sizeof(out_) - n, e.pose);
    if (e.state == 1) {
      snprintf_P(out_ + n, sizeof(out_) - n, SATS_FMT(" clamped=%d noop=%d"), static_cast<int>(e.clamped),
                 static_cast<int>(e.noop));
    }
  }
  emit_(user_, out_);
}

bool Controller::replayed(const char* seq_text, uint32_t seq, uint8_t cmd, int32_t a0, int32_t a1, uint32_t now) {
  for (uint8_t k = 0; k < kCacheSize; ++k) {
    const Entry& e = cache_[k];
    if (!e.used || e.seq != seq) continue;
    if (e.cmd != cmd || e.a0 != a0 || e.a1 != a1) {
      err(seq_text, E_SEQ);
    } else if (e.state == 0) {  // still running: the retry joins it
      uint32_t el = now - motion_.start;
      uint32_t left = el >= motion_.dur ? 0 : motion_.dur - el;
      snprintf_P(out_, sizeof(out_), SATS_FMT("%s ACK ms=%lu"), seq_text, static_cast<unsigned long>(left));
      emit_(user_, out_);
    } else {
      emit_state_line(seq, e.state == 2 ? 2 : e.state == 1 ? 1 : 0, e);
    }
    return true;
  }
  return false;
}

void Controller::start(const char* seq_text, uint32_t seq, uint8_t cmd, int32_t a0, int32_t a1, Pose to,
                       bool has_via, uint32_t dur, bool clamped, uint32_t now) {
  Motion& m = motion_;
  m.from = pose_;
  m.stuck = -1;
  for (int a = 0; a < NUM_AXES && m.stuck < 0; ++a) {
    bool moving = to.p[a] != pose_.p[a] || (a == AX_H && has_via);
    if (moving && (stuck_mask_ & (1 << a))) m.stuck = static_cast<int8_t>(a);
  }
  if (m.stuck >= 0) {
    to.p[m.stuck] = pose_.p[m.stuck];
    if (m.stuck == AX_H && has_via) {  // the magnet only switches at the bottom
      to = pose_;
      has_via = false;
    }
  }
  m.active = true;
  m.seq = seq;
  m.start = now;
  m.dur = dur;
  m.to = to;
  m.has_via = m.switch_mag = has_via;
  m.via = kHoistStrokeMm;
  m.clamped = clamped;
  m.entry = next_entry_;
  next_entry_ = static_cast<uint8_t>((next_entry_ + 1) % kCacheSize);
  Entry& e = cache_[m.entry];
  memset(&e, 0, sizeof(e));
  e.seq = seq;
  e.used = 1;
  e.cmd = cmd;
  e.a0 = a0;
  e.a1 = a1;
  snprintf_P(out_, sizeof(out_), SATS_FMT("%s ACK ms=%lu"), seq_text, static_cast<unsigned long>(dur));
  emit_(user_, out_);
}

Pose Controller::interp(uint32_t elapsed) const {
  const Motion& m = motion_;
  if (elapsed >= m.dur) return m.to;
  int32_t el = static_cast<int32_t>(elapsed), dur = static_cast<int32_t>(m.dur);
  Pose out;
  for (int a = 0; a < NUM_AXES; ++a) {
    int32_t from = m.from.p[a], to = m.to.p[a], p;
    if (a == AX_H && m.has_via) {
      int32_t v = m.via, d1 = dur * kDownEndPct / 100, d2 = dur * kUpStartPct / 100;
      if (el < d1) {
        p = from + (v - from) * el / d1;
      } else if (el < d2) {
        p = v;
      } else {
        p = v + (to - v) * (el - d2) / (dur - d2);
      }
    } else {
      p = from + (to - from) * el / dur;
    }
    out.p[a] = static_cast<int16_t>(p);
  }
  bool late = m.switch_mag && 2 * el >= dur;
  out.mag = late ? m.to.mag : m.from.mag;
  out.held = late ? m.to.held : m.from.held;
  return out;
}

void Controller::complete() {
  Motion& m = motion_;
  Entry& e = cache_[m.entry];
  e.pose = m.to;
  e.clamped = m.clamped;
  e.noop = same_pose(m.to, m.from);
  if (m.stuck >= 0) {
    e.state = 2;
    e.code = E_STUCK;
    e.axis = static_cast<uint8_t>(m.stuck);
    last_err_ = E_STUCK;
  } else {
    e.state = 1;
  }
  pose_ = m.to;
  m.active = false;
  emit_state_line(m.seq, e.state == 2 ? 2 : 1, e);
}

void Controller::abort_motion(uint32_t now, Error code) {
  Motion& m = motion_;
  Entry& e = cache_[m.entry];
  pose_ = interp(now - m.start);
  e.pose = pose_;
  e.state = 2;
  e.code = code;
  last_err_ = code;
  m.active = false;
  emit_state_line(m.seq, 2, e);
}

void Controller::tick(uint32_t now) {
  if (!motion_.active) return;
  if (now - motion_.start >= motion_.dur) {
    complete();
  } else if (config_.watchdog_ms && now - last_rx_ >= config_.watchdog_ms) {
    abort_motion(now, E_WATCHDOG);
  }
}

Pose Controller::pose_at(uint32_t now) const { return motion_.active ? interp(now - motion_.start) : pose_; }

void Controller::status(const char* seq, uint32_t now) {
  char name[kMaxName];
  int n = snprintf_P(out_, sizeof(out_), SATS_FMT("%s OK "), seq);
  n += format_state(out_ + n, sizeof(out_) - n, pose_at(now));
  snprintf_P(out_ + n, sizeof(out_) - n, SATS_FMT(" busy=%d err=%s"), motion_.active ? 1 : 0,
             name_at(kErrorNames, last_err_, name));
  emit_(user_, out_);
}

}  // namespace sats
