// curiosom_accel: Memsic 2125 dual-axis accelerometer -> USB serial line protocol.
//
// Steps 1-2 of thesis section 2.3.2 run here, fast; the PC does the weighted mean (eq 2.29)
// when the agent asks for a reading (hardware/accelerometer.py).
//   1. Pick one of K measurements so that short, high peaks caused by impacts are dropped.
//   2. Scale to mg (1000 ~ 1 g); the PC maps mg to [-1, 1] with its calibration.
//
// Timing: both axes are timed at once, by interrupts on every edge of D2 and D3 (INT0, INT1)
// that read the free-running Timer1 (0.5 us per tick at 16 MHz). Every ~10 ms cycle of the
// sensor gives one measurement (high time T1 and period T2) per axis, so values go out at the
// sensor's own rate of about 100 Hz (the old pulseIn() loop timed one pulse at a time and
// managed 10-15 values/s).
//
// Step 1 at that rate: the thesis takes ~4 fresh measurements per value and keeps the one
// closest to the last accepted value. At one value per measurement the K candidates must be
// the K newest, and over such overlapping windows "closest to the last accepted" keeps
// choosing the same sample (its distance is 0) until it leaves the window. So each value is
// the one of the K newest measurements closest to their per-axis median: a real measurement,
// never a peak of fewer than K / 2 cycles (2 of K = 5), about 2 periods (20 ms) behind.
// Build with -DTHESIS_PEAK_FILTER=1 for the thesis's own rule: K = 4 fresh measurements per
// value, the one closest to the last accepted value, so about 25 values/s.
//
// Protocol version 1 (unchanged), 115200 baud, ASCII lines ending in '\n' (docs/hardware.md):
//   READY curiosom-accel 1 k=5 period_us=<T2> timing=edges filter=median   once after reset
//                                            (filter=thesis with THESIS_PEAK_FILTER)
//   A <x_mg> <y_mg>*HH                          one value; HH = XOR of the bytes before '*'
//   E <text>                                    a problem, e.g. "E nopulse x"
//
// Wiring (Parallax Memsic 2125 module): Xout -> D2, Yout -> D3, Vdd -> 5V, GND -> GND.
// Tout (temperature) is not used. Timer1 is taken (no Servo library, no PWM on D9/D10).

const uint8_t PIN_X = 2;                   // PD2, INT0
const uint8_t PIN_Y = 3;                   // PD3, INT1
const uint8_t MASK_X = 1 << 2;             // bit in PIND
const uint8_t MASK_Y = 1 << 3;
#ifndef THESIS_PEAK_FILTER
#define THESIS_PEAK_FILTER 0
#endif
// Candidates per value (thesis: "~4"); for the median rule odd, so the median is one of them.
const uint8_t K = THESIS_PEAK_FILTER ? 4 : 5;
const unsigned long NOPULSE_MS = 30;       // 3 periods without a whole cycle: no sensor
const unsigned long BAUD = 115200UL;
const uint16_t TICKS_PER_MS = F_CPU / 8 / 1000;
// A cycle outside 5..20 ms is no sensor period (e.g. the first one after a dead spell).
const uint16_t T2_MIN = 5 * TICKS_PER_MS, T2_MAX = 20 * TICKS_PER_MS;

// The Memsic 2125 outputs a ~100 Hz square wave per axis whose duty cycle is 50 % at 0 g and
// changes by 12.5 % per g, so a = (T1 / T2 - 0.5) / 0.125 g = 8000 * T1 / T2 - 4000 mg.
// Both axes share one oscillator: their rising edges come together.

struct Axis {
  uint8_t mask;
  uint16_t rise;            // Timer1 at the last rising edge
  uint16_t high;            // T1 of the cycle under way
  bool haveRise, haveHigh;
  volatile uint16_t t1, t2; // the last whole cycle, in Timer1 ticks
  volatile uint8_t seq;     // bumped for every whole cycle
};

Axis ax = {MASK_X, 0, 0, false, false, 0, 0, 0};
Axis ay = {MASK_Y, 0, 0, false, false, 0, 0, 0};
uint8_t lastPins = 0;

static void edge(Axis &a, uint8_t pins, uint16_t now) {
  if (pins & a.mask) {  // rising: a cycle ends and the next begins
    uint16_t t2 = (uint16_t)(now - a.rise);  // Timer1 wraps every 32.8 ms, > 3 periods
    if (a.haveRise && a.haveHigh && t2 >= T2_MIN && t2 <= T2_MAX) {
      a.t1 = a.high;
      a.t2 = t2;
      a.seq++;
    }
    a.rise = now;
    a.haveRise = true;
    a.haveHigh = false;
  } else if (a.haveRise) {
    a.high = (uint16_t)(now - a.rise);
    a.haveHigh = true;
  }
}

// Both interrupts land here and look at both pins: when the two rising edges coincide, the
// first interrupt times both, and the second (pending meanwhile) finds nothing changed.
static void onEdges(uint8_t pins, uint16_t now) {
  uint8_t changed = pins ^ lastPins;
  lastPins = pins;
  if (changed & MASK_X) edge(ax, pins, now);
  if (changed & MASK_Y) edge(ay, pins, now);
}

static void isrEdges() {
  uint16_t now = TCNT1;
  onEdges(PIND & (MASK_X | MASK_Y), now);
}

struct Cycle {
  uint16_t t1, t2;
  uint8_t seq;
};

static Cycle take(const Axis &a) {
  noInterrupts();
  Cycle c = {a.t1, a.t2, a.seq};
  interrupts();
  return c;
}

static long toMg(const Cycle &c) {
  return (long)((8000UL * c.t1) / c.t2) - 4000L;
}

unsigned long lastErrorMs = 0;

static void reportError(const char *what) {
  // At most one error line a second: the PC only needs to know, not to drown.
  unsigned long now = millis();
  if (now - lastErrorMs < 1000UL && lastErrorMs != 0) return;
  lastErrorMs = now;
  Serial.print(F("E "));
  Serial.println(what);
}

static long median(const long v[K]) {
  // Sort a copy (insertion sort of K values); for even K the mean of the middle two.
  long s[K];
  for (uint8_t i = 0; i < K; i++) s[i] = v[i];
  for (uint8_t i = 1; i < K; i++) {
    long x = s[i];
    int8_t j = i - 1;
    while (j >= 0 && s[j] > x) { s[j + 1] = s[j]; j--; }
    s[j + 1] = x;
  }
  return (s[(K - 1) / 2] + s[K / 2]) / 2;
}

static void sendValue(long x, long y) {
  char line[32];
  snprintf(line, sizeof line, "A %ld %ld", x, y);
  uint8_t sum = 0;
  for (char *p = line; *p; p++) sum ^= (uint8_t)*p;
  Serial.print(line);
  Serial.print('*');
  if (sum < 0x10) Serial.print('0');
  Serial.println(sum, HEX);  // println ends in "\r\n"; the PC strips the '\r'
}

// The K newest measurements, oldest overwritten first.
long cx[K], cy[K];
uint8_t filled = 0, head = 0;

long lastX = 0, lastY = 0;
bool haveLast = false;

static void measurement(long x, long y) {
  cx[head] = x;
  cy[head] = y;
  head = (head + 1) % K;
  if (filled < K) filled++;
  if (filled < K) return;
#if THESIS_PEAK_FILTER
  filled = 0;  // the next value takes K fresh measurements
  if (!haveLast) {
    // No history yet: the per-axis median is the safest first value.
    x = median(cx);
    y = median(cy);
    haveLast = true;
  } else {
    // Closest of K to the last accepted value (squared distance; fits in 32 bits for |a| <= 4 g).
    uint8_t best = 0;
    long bestD = 0x7FFFFFFFL;
    for (uint8_t k = 0; k < K; k++) {
      long dx = cx[k] - lastX, dy = cy[k] - lastY;
      long d = dx * dx + dy * dy;
      if (d < bestD) { bestD = d; best = k; }
    }
    x = cx[best];
    y = cy[best];
  }
  lastX = x;
  lastY = y;
  sendValue(x, y);
#else
  // Of the K newest, the measurement closest to their per-axis median (squared distance;
  // fits in 32 bits for |a| <= 4 g), newest first on a tie.
  long mx = median(cx), my = median(cy);
  uint8_t best = 0;
  long bestD = 0x7FFFFFFFL;
  for (uint8_t j = 0; j < K; j++) {
    uint8_t k = (head + K - 1 - j) % K;
    long dx = cx[k] - mx, dy = cy[k] - my;
    long d = dx * dx + dy * dy;
    if (d < bestD) { bestD = d; best = k; }
  }
  sendValue(cx[best], cy[best]);
#endif
}

uint8_t seenX = 0, seenY = 0;
unsigned long lastCycleMs = 0;

void setup() {
  Serial.begin(BAUD);
  pinMode(PIN_X, INPUT);
  pinMode(PIN_Y, INPUT);
  TCCR1A = 0;             // Timer1: normal mode, free running,
  TCCR1B = _BV(CS11);     // clock / 8 = 2 MHz at 16 MHz
  lastPins = PIND & (MASK_X | MASK_Y);
  attachInterrupt(digitalPinToInterrupt(PIN_X), isrEdges, CHANGE);
  attachInterrupt(digitalPinToInterrupt(PIN_Y), isrEdges, CHANGE);
  // Wait for a first whole cycle (the sensor needs a moment after power-up) to report T2.
  unsigned long t0 = millis();
  while (take(ax).seq == 0 && millis() - t0 < 100UL) {
  }
  Cycle c = take(ax);
  if (c.seq == 0) reportError("nopulse x");
  seenX = c.seq;
  seenY = take(ay).seq;
  lastCycleMs = millis();
  Serial.print(F("READY curiosom-accel 1 k="));
  Serial.print(K);
  Serial.print(F(" period_us="));
  Serial.print((unsigned long)c.t2 / (F_CPU / 8000000UL));  // ticks -> us
  Serial.println(THESIS_PEAK_FILTER ? F(" timing=edges filter=thesis") : F(" timing=edges filter=median"));
}

void loop() {
  Cycle x = take(ax), y = take(ay);
  unsigned long now = millis();
  if (x.seq == seenX || y.seq == seenY) {  // wait until both axes finished a new cycle
    if (now - lastCycleMs > NOPULSE_MS) {
      reportError(x.seq == seenX ? "nopulse x" : "nopulse y");
      lastCycleMs = now;
      // Forget half-timed cycles before Timer1 wraps: the next edges start afresh. The
      // candidates from before the dead spell are from another moment: start over too.
      noInterrupts();
      ax.haveRise = ay.haveRise = false;
      interrupts();
      filled = 0;
      haveLast = false;
    }
    return;
  }
  seenX = x.seq;
  seenY = y.seq;
  lastCycleMs = now;
  measurement(toMg(x), toMg(y));
}
