"""The Arduino sketch itself, two ways.

- Built for the ATmega328P with avr-g++ against Debian's Arduino core (``arduino-core-avr``,
  ``gcc-avr``): it compiles, links and fits an Uno.
- Built for the host with g++ against a small stand-in for the Arduino core that plays a
  scripted Memsic 2125: square waves on D2 and D3 in simulated time (Timer1 ticks of 0.5 us),
  rising edges together as on the real sensor (one oscillator), each edge delivered through
  the sketch's attached interrupt handlers. Its serial output is read by our parser, and by the
  host's ``Accelerometer`` and its filter.
"""
from __future__ import annotations

import asyncio
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from hardware.accelerometer import Accelerometer, DeviceMessage, LineParser, Ready, Sample
from hardware.config import load_config
from hardware.emulators import EMULATED_TOML

SKETCH = Path(__file__).resolve().parent.parent / "hardware" / "arduino" / "curiosom_accel" / "curiosom_accel.ino"
K = 5

# Just enough of the Arduino core for this sketch. stdin gives one sensor period per line:
# "x y" accelerations in mg (optionally "x y T2_us", default 10000), or "flat" (10 ms with
# both outputs low). Each period: both pins rise together at its start, each falls after
# T1 = T2 (0.5 + a / 8000). Time advances by 100 us per millis() call (the sketch's busy
# loop) or by delay(); every edge that falls due sets PIND and calls the interrupt handler of
# each pin that changed, the second one 5 us (10 ticks) after the first, as the AVR would.
# At the end of stdin the simulated time in microseconds goes to stderr.
STUB = r"""
#include <cstdio>
#include <cstdlib>
#include <cstdint>
#include <cstring>
#include <algorithm>
#include <vector>
#define F(s) (s)
#define INPUT 0
#define CHANGE 1
#define HEX 16
#define F_CPU 16000000UL
#define CS11 1
#define _BV(b) (1u << (b))
static uint8_t TCCR1A, TCCR1B, sim_pins;
static uint64_t sim_t, isr_t, period_end;
#define PIND (sim_pins)
#define TCNT1 ((uint16_t)isr_t)
static void (*handlers[2])() = {nullptr, nullptr};
inline uint8_t digitalPinToInterrupt(uint8_t p) { return p == 2 ? 0 : (p == 3 ? 1 : 255); }
inline void attachInterrupt(uint8_t n, void (*f)(), int) { handlers[n] = f; }
inline void noInterrupts() {}
inline void interrupts() {}
inline void pinMode(uint8_t, uint8_t) {}
struct SimEdge { uint64_t t; uint8_t mask; bool rise; };
static std::vector<SimEdge> sim_edges;
static size_t sim_next;
static void sim_period() {
  char buf[64];
  if (!fgets(buf, sizeof buf, stdin)) {
    fflush(stdout);
    fprintf(stderr, "%llu\n", (unsigned long long)(sim_t / 2));
    exit(0);
  }
  sim_edges.clear();
  sim_next = 0;
  uint64_t t0 = period_end;
  if (strncmp(buf, "flat", 4) == 0) { period_end = t0 + 20000; return; }
  long x = 0, y = 0;
  double t2_us = 10000;
  sscanf(buf, "%ld %ld %lf", &x, &y, &t2_us);
  uint64_t T2 = (uint64_t)(t2_us * 2 + 0.5);
  uint64_t fx = t0 + (uint64_t)(T2 * (0.5 + x / 8000.0) + 0.5);
  uint64_t fy = t0 + (uint64_t)(T2 * (0.5 + y / 8000.0) + 0.5);
  sim_edges.push_back({t0, 4 | 8, true});
  if (fx == fy) sim_edges.push_back({fx, 4 | 8, false});
  else { sim_edges.push_back({std::min(fx, fy), (uint8_t)(fx < fy ? 4 : 8), false});
         sim_edges.push_back({std::max(fx, fy), (uint8_t)(fx < fy ? 8 : 4), false}); }
  period_end = t0 + T2;
}
static void sim_advance(uint64_t dt) {
  uint64_t until = sim_t + dt;
  for (;;) {
    if (sim_next == sim_edges.size()) {
      if (period_end > until) break;
      sim_period();
      continue;
    }
    SimEdge e = sim_edges[sim_next];
    if (e.t > until) break;
    sim_next++;
    uint8_t before = sim_pins;
    sim_pins = e.rise ? (sim_pins | e.mask) : (sim_pins & ~e.mask);
    int late = 0;
    for (int n = 0; n < 2; n++)
      if (((before ^ sim_pins) >> (2 + n)) & 1) { isr_t = e.t + 10 * late++; if (handlers[n]) handlers[n](); }
  }
  sim_t = until;
}
inline unsigned long millis() { sim_advance(200); return (unsigned long)(sim_t / 2000); }
inline void delay(unsigned long ms) { sim_advance(2000ULL * ms); }
struct SerialStub {
  void begin(unsigned long) {}
  void print(const char *s) { fputs(s, stdout); }
  void print(char c) { fputc(c, stdout); }
  void print(long v) { printf("%ld", v); }
  void print(unsigned long v) { printf("%lu", v); }
  void print(int v) { printf("%d", v); }
  void print(uint8_t v) { printf("%u", v); }
  void print(unsigned v, int base) { printf(base == 16 ? "%X" : "%u", v); }
  template <class T> void println(T v) { print(v); fputs("\r\n", stdout); }
  template <class T> void println(T v, int base) { print((unsigned)v, base); fputs("\r\n", stdout); }
};
static SerialStub Serial;
"""

MAIN = r"""
#include "Arduino.h"
#include "sketch.cpp"
int main() { setup(); for (;;) loop(); }
"""


def build_for_host(d: Path, *defines: str) -> Path:
    if shutil.which("g++") is None:
        pytest.skip("g++ not available")
    (d / "Arduino.h").write_text(STUB)
    (d / "sketch.cpp").write_text(SKETCH.read_text())
    (d / "main.cpp").write_text(MAIN)
    exe = d / "accel"
    r = subprocess.run(["g++", "-std=c++11", "-Wall", "-Werror", "-Wno-unused-function", "-O1", *defines,
                        "-o", str(exe), str(d / "main.cpp")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return exe


@pytest.fixture(scope="module")
def sketch_bin(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_for_host(tmp_path_factory.mktemp("sketch"))


def run_sketch(exe: Path, periods: list[str]) -> tuple[list[object], float, bytes]:
    """Events the sketch printed, and the simulated seconds it ran."""
    r = subprocess.run([str(exe)], input=("\n".join(periods) + "\n").encode(), capture_output=True,
                       timeout=30)
    p = LineParser()
    events = p.feed(r.stdout)
    assert p.bad_checksum == 0 and p.garbage == 0, r.stdout
    return events, int(r.stderr.decode().strip()) / 1e6, r.stdout


def expected_values(cands: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """The sketch's rule, written out again: for each measurement from the K-th on, of the K
    newest the one closest to their per-axis median (for even K the mean of the middle two,
    rounded toward zero as C does), newest first on a tie."""
    def med(v: list[int]) -> int:
        s = sorted(v)
        return int((s[(K - 1) // 2] + s[K // 2]) / 2)
    out = []
    for n in range(K - 1, len(cands)):
        w = cands[n - K + 1:n + 1][::-1]  # newest first
        mx, my = med([c[0] for c in w]), med([c[1] for c in w])
        out.append(min(w, key=lambda c: (c[0] - mx) ** 2 + (c[1] - my) ** 2))
    return out


def periods_of(cands: list[tuple[int, int]]) -> list[str]:
    # A measurement is complete at the next rising edge: one extra period closes the last.
    return [f"{x} {y}" for x, y in cands] + ["0 0"]


def test_sketch_ready_then_peak_filtered_values(sketch_bin: Path) -> None:
    # Even mg give exact pulse widths in 0.5 us ticks at T2 = 10 ms. The first period is the
    # start-up measurement (READY reports its T2); then one measurement per period.
    # Impacts: one lasting two cycles, then two single ones; at most two in any five periods.
    cands = [(100, -200), (108, -196), (92, -204), (2000, 2000), (1500, 1500), (104, -192),
             (112, -188), (108, -190), (3000, 0), (116, -184), (120, -180), (114, -186),
             (-2000, 0), (118, -182),
             (400, -400), (420, -420), (396, -404), (380, -380), (390, -390)]  # a real change
    events, _, _ = run_sketch(sketch_bin, ["0 0"] + periods_of(cands))
    assert isinstance(events[0], Ready) and events[0].version == 1, events
    info = events[0].info
    assert "k=5" in info and "period_us=10000" in info and "timing=edges" in info and "filter=median" in info
    got = [e.values for e in events if isinstance(e, Sample)]
    assert got == expected_values(cands), got
    assert got[0] == (108, -196)  # the median of the first five, itself a measurement
    assert not {(2000, 2000), (1500, 1500), (3000, 0), (-2000, 0)} & set(got), "peaks pass"
    assert len(got) == len(cands) - K + 1  # one value per measurement
    assert got[-1][0] >= 380  # the filter follows a real change of posture


def test_the_thesis_filter_is_a_build_switch(tmp_path: Path) -> None:
    # -DTHESIS_PEAK_FILTER=1: K = 4 fresh measurements per value, the one closest to the last
    # accepted value (the first value: the per-axis median), so a quarter of the rate.
    exe = build_for_host(tmp_path, "-DTHESIS_PEAK_FILTER=1")
    first = [(100, -200), (108, -196), (92, -204), (2000, 2000)]
    impulse = [(1500, 1500), (104, -192), (3000, 0), (-2000, 0)]
    drift = [(400, -400), (420, -420), (396, -404), (380, -380)]
    events, _, _ = run_sketch(exe, ["0 0"] + periods_of(first + impulse + drift))
    assert isinstance(events[0], Ready) and "k=4" in events[0].info and "filter=thesis" in events[0].info
    assert [e.values for e in events if isinstance(e, Sample)] == [(104, -198), (104, -192), (380, -380)]
    events, seconds, _ = run_sketch(exe, periods_of([(0, 0)] * 200))
    assert 23 <= sum(isinstance(e, Sample) for e in events) / seconds <= 25


def test_both_axes_at_the_full_rate(sketch_bin: Path) -> None:
    # 2 s of a slowly tilting robot: every 10 ms period gives one value with both axes' duty
    # cycles exact (the shared rising edge is timed once for both axes, not 5 us apart).
    n = 200
    cands = [(2 * (i // 2) - 200, 300 - 2 * (i // 3)) for i in range(n)]
    events, seconds, _ = run_sketch(sketch_bin, periods_of(cands))
    samples = [e.values for e in events if isinstance(e, Sample)]
    assert seconds == pytest.approx(2.01, abs=0.02)
    rate = len(samples) / seconds
    assert 95 <= rate <= 101, (len(samples), seconds)
    assert set(samples[1:]) <= set(cands), "values are measured duty cycles, nothing in between"
    # A warmer sensor runs faster (shorter T2): the rate follows it, the values do not move.
    events, seconds, _ = run_sketch(sketch_bin, [f"{x} {y} 8000" for x, y in cands] + ["0 0 8000"])
    samples = [e.values for e in events if isinstance(e, Sample)]
    assert 120 <= len(samples) / seconds <= 126 and set(samples[1:]) <= set(cands)


def test_sketch_reports_a_flat_sensor_pin(sketch_bin: Path) -> None:
    events, _, _ = run_sketch(sketch_bin, ["0 0"] * 8 + ["flat"] * 10 + ["40 -40"] * 8)
    assert [e.text for e in events if isinstance(e, DeviceMessage)] == ["nopulse x"]
    samples = [e.values for e in events if isinstance(e, Sample)]
    assert samples[0] == (0, 0) and samples[-1] == (40, -40)
    # Nothing made up from the half cycles around the dead spell.
    assert set(samples) == {(0, 0), (40, -40)}, samples


def test_sketch_output_feeds_the_host_filter_at_100_hz(sketch_bin: Path) -> None:
    # End to end on the host side: one simulated second of the sketch's output through
    # Accelerometer (parser, calibration, stack): one read averages about 100 values, the
    # number the filter of eqs 2.29-2.30 is sized for (stack = 100).
    n = 101
    cands = [(0, -1000 + 2 * (i % 3)) for i in range(n)]  # lying on the back, a little noise
    _, seconds, out = run_sketch(sketch_bin, periods_of(cands))
    cfg = load_config(EMULATED_TOML).accelerometer
    assert cfg.stack == 100

    async def go() -> tuple[np.ndarray, int, float]:
        reader = asyncio.StreamReader()
        reader.feed_data(out)

        async def opener(**_: object) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
            return reader, _NullWriter()  # type: ignore[return-value]
        acc = Accelerometer(cfg, opener=opener)
        await acc.connect()
        for _ in range(100):
            await asyncio.sleep(0)
            if acc.parser.samples >= n - K:
                break
        tilt = acc.read()
        n_read = acc.filter.last_read_n
        await acc.close()
        return tilt, n_read, seconds
    tilt, n_read, seconds = asyncio.run(go())
    assert 95 <= n_read <= 100 and seconds == pytest.approx(1.0, abs=0.03)
    assert np.allclose(tilt, [0.0, -1.0], atol=0.01)


class _NullWriter:
    def close(self) -> None:
        pass


# -- the real target ------------------------------------------------------------------------
ARDUINO_AVR = Path("/usr/share/arduino/hardware/arduino/avr")
UNO_FLASH = 32256  # boards.txt: uno.upload.maximum_size (32 KiB less the bootloader)
UNO_RAM = 2048


def test_sketch_builds_for_the_atmega328p(tmp_path: Path) -> None:
    if not (ARDUINO_AVR / "cores" / "arduino" / "Arduino.h").exists() or shutil.which("avr-g++") is None:
        if os.environ.get("CI"):
            pytest.fail("arduino-core-avr and gcc-avr are installed by .ci/run")
        pytest.skip("arduino-core-avr / gcc-avr not installed (apt-get install arduino-core-avr gcc-avr)")
    core, variant = ARDUINO_AVR / "cores" / "arduino", ARDUINO_AVR / "variants" / "standard"
    common = ["-mmcu=atmega328p", "-DF_CPU=16000000L", "-DARDUINO=10807", "-DARDUINO_AVR_UNO",
              "-DARDUINO_ARCH_AVR", "-Os", "-ffunction-sections", "-fdata-sections", "-flto",
              f"-I{core}", f"-I{variant}"]
    cxx = ["avr-g++", "-std=gnu++11", "-fno-exceptions", "-fno-threadsafe-statics", "-fpermissive", *common]
    cc = ["avr-gcc", "-std=gnu11", *common]
    objs = []

    def build(cmd: list[str], src: Path, obj: Path) -> None:
        r = subprocess.run([*cmd, "-c", str(src), "-o", str(obj)], capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, f"{src.name}: {r.stderr}"
        objs.append(str(obj))
    # The IDE's preprocessing of a .ino is only "#include <Arduino.h>" on top here: every
    # function is defined before it is used.
    sketch = tmp_path / "curiosom_accel.cpp"
    sketch.write_text("#include <Arduino.h>\n#line 1 \"curiosom_accel.ino\"\n" + SKETCH.read_text())
    r = subprocess.run([*cxx, "-Wall", "-Wextra", "-Werror", "-c", str(sketch), "-o", str(tmp_path / "sketch.o")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    objs.append(str(tmp_path / "sketch.o"))
    r = subprocess.run([*cxx, "-Wall", "-Wextra", "-Werror", "-DTHESIS_PEAK_FILTER=1", "-c", str(sketch),
                        "-o", str(tmp_path / "sketch_thesis.o")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, "with THESIS_PEAK_FILTER: " + r.stderr
    for src in sorted(core.iterdir()):
        if src.suffix == ".c":
            build([*cc, "-w"], src, tmp_path / f"{src.name}.o")
        elif src.suffix == ".cpp":
            # Debian's avr-gcc 5.4 float.h leaves DECIMAL_DIG undefined in C++11 (WString.cpp).
            build([*cxx, "-w", "-DDECIMAL_DIG=__DECIMAL_DIG__"], src, tmp_path / f"{src.name}.o")
        elif src.suffix == ".S":
            build(["avr-gcc", "-x", "assembler-with-cpp", *common], src, tmp_path / f"{src.name}.o")
    elf = tmp_path / "curiosom_accel.elf"
    r = subprocess.run(["avr-gcc", "-mmcu=atmega328p", "-Os", "-flto", "-fuse-linker-plugin",
                        "-Wl,--gc-sections", "-o", str(elf), *objs, "-lm"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    size = subprocess.run(["avr-size", "-A", str(elf)], capture_output=True, text=True, check=True).stdout
    sections = {f[0]: int(f[1]) for f in (line.split() for line in size.splitlines()) if len(f) >= 2 and f[1].isdigit()}
    flash = sections.get(".text", 0) + sections.get(".data", 0)
    ram = sections.get(".data", 0) + sections.get(".bss", 0)
    assert 0 < flash <= UNO_FLASH, size
    assert 0 < ram <= UNO_RAM - 512, size  # leave room for the stack and Serial's buffers
    # Edges are timed by interrupts now; the blocking pulseIn() loop is gone.
    syms = subprocess.run(["avr-nm", str(elf)], capture_output=True, text=True, check=True).stdout
    assert "pulseIn" not in syms and "isrEdges" in syms
    print(f"ATmega328P build: flash {flash} of {UNO_FLASH} bytes, RAM {ram} of {UNO_RAM}")
