// N emulated Raspberry Pi Picos (rp2040js) running the real MicroPython rp2 UF2, on one
// RS-485 bus, in lockstep on one emulated clock.
//
//   node host/loopback/rp2040/pico.mjs --image-dir DIR
//
// Protocol: one JSON object per stdin line, one JSON answer per stdout line (in order).
//   {"op":"init", "boards":[{"flash":PATH|null, "rotor":N, "seed":N}], "spt":1600,
//    "home_width":22, "optics":{beam_rad, ambient, noise, saturation, flicker, flicker_hz,
//    pwm, pwm_duty, pwm_hz}, "quantum_us":20,
//    "record":false, "echo":false}                        -> {"ok":true, "baud_us":...}
//   {"op":"target", "board":i, "pts":[[t_us, angle_rad, amp_counts], ...]}   (amp 0: hidden)
//   {"op":"host", "data":HEX}   the host's bytes enter the bus now (after its earlier ones)
//   {"op":"cdc", "board":i, "data":HEX}   bytes typed into board i's USB serial port
//   {"op":"run", "t":T_US}      run every board to world µs T (never backwards) ->
//       {"t":T, "host":[[t_end_us, byte], ...], "cdc":{i:HEX}, "ev":[...], "c":{counters}}
//   {"op":"dump", "board":i, "path":P}   write board i's flash (2 MiB) to P
//   {"op":"reset", "board":i}   press reset (a fresh emulator that keeps the flash)
//   {"op":"state", "board":i}   rotor steps, pins, DE, boot time, UART baud
//   {"op":"signal", "board":i, "t":T, "rotor":R}   the noise-free LED return there (tests)
//   {"op":"light", "optics":{flicker, flicker_hz, pwm, pwm_duty, pwm_hz}}   the room's light
//   {"op":"ambient", "t":T}     the ambient light at world µs T, noise-free (tests)
//   {"op":"prof", "board":i, "ns":N, "stack":[LO, HI]}   a profiler (diagnostics): from now
//       sample board i's PC and LR every N ns of executed time (0: stop); where the PC is in
//       [LO, HI), also 48 stack words (then, for gc_alloc's range on the v1.27.0 image, the
//       bytecode of the function being called) and the time -> the samples since the last
//       call, {"samples":[t_us, pc, lr, ...], "stacks":[pc, [words..., t_us], ...]}.
//       firmware/README.md, "Why a new name broke the node", says how it was read.
//
// What the harness adds to rp2040js 1.4.3 (see shared/rp2040/README.md for the defects):
// - a PL011 model (PacedUart): 32-byte FIFOs, bytes shifted out at the programmed baud rate in
//   emulated time (start + data + stop bits), TX interrupt on the FIFO level passing its
//   trigger level (not on every interrupt check), RX level and 32-bit-time receive timeout
//   interrupts, BUSY/TXFE/TXFF flags, so txdone() and flush() wait as on silicon;
// - flash erase/program: the boot ROM's flash_range_erase/program are patched to a BKPT that
//   the harness executes on the emulated flash (the filesystem persists); the other ROM flash
//   helpers return at once;
// - USB CDC input queued and fed as the 512-byte emulated buffer has room;
// - machine.reset() and watchdog expiry: a fresh emulator keeping the flash (world time goes on);
// - the bus: a node drives the line while its DE pin is high; it hears nothing while DE is
//   high; bytes from two drivers overlapping in time collide (garbled, counted);
// - the world at the pins: STEP rising edges (while /EN low) move a rotor by DIR, the home
//   switch input follows the rotor, the photodiode ADC channel is evaluated per conversion
//   from the rotor angle, the LED pin and the target line Python sends (angle, amplitude),
//   on an ambient light with SimBoard's mains flicker and PWM lighting (firmware/simboard.py);
// - a PIO timing model: rp2040js executes PIO instructions back to back from a JS timer,
//   ignoring clock dividers and delays; here each enabled state machine executes its next
//   instruction when the emulated clock reaches it, (1 + delay) x its clock divider system
//   cycles after the one before (a stalled instruction is retried every SM clock; a `jmp x--`
//   to itself without delay is taken in one go: x + 1 SM clocks), and pin edges it makes
//   are stamped with that time. So STEP edges from the firmware's PIO step generator come
//   at the times the silicon would make them. rp2040js's FIFOs are 4 words whatever the
//   join bits say: a TX join (SHIFTCTRL.FJOIN_TX) makes it 8 here, as on silicon.
// Events (record:true): [t_us, board, kind, value]; kinds: "S" step edge (value: rotor),
// "D" DE level, "T" UART byte start (value byte) and "E" its stop bit's end, "H" host byte
// start, "h" its end, "R" byte delivered to the board's RX, "X" boot/reset, "A" a photodiode
// ADC conversion (value: its 12-bit count), "L" the LED pin's level.

import { readFileSync, writeFileSync } from "node:fs";
import path from "node:path";
import readline from "node:readline";
import { pathToFileURL } from "node:url";

const ROOT = process.argv.includes("--root") ? process.argv[process.argv.indexOf("--root") + 1]
  : path.resolve(path.dirname(new URL(import.meta.url).pathname), "..", "..", "..");
const { BasePeripheral, RP2040, USBCDC, ConsoleLogger, LogLevel } = await import(pathToFileURL(
  path.join(ROOT, "tests", "node_modules", "rp2040js", "dist", "esm", "index.js")).href);

const FLASH_BYTES = 2 * 1024 * 1024;
const PIN = { tx: 0, rx: 1, de: 2, step: 10, dir: 11, en: 12, led: 16, home: 17 };
const ADC_CH = 0; // GP26

function arg(name, dflt) {
  const i = process.argv.indexOf(name);
  return i >= 0 ? process.argv[i + 1] : dflt;
}

// ---------------------------------------------------------------- images
const imageDir = arg("--image-dir", "");
const bootrom = new Uint32Array(readFileSync(path.join(imageDir, "rp2040-bootrom-b1.bin")).buffer.slice(0));
const uf2Flash = (() => {
  const data = readFileSync(path.join(imageDir, "micropython-v1.27.0-RPI_PICO.uf2"));
  const flash = new Uint8Array(FLASH_BYTES).fill(0xff);
  for (let off = 0; off + 512 <= data.length; off += 512) {
    const m0 = data.readUInt32LE(off), m1 = data.readUInt32LE(off + 4);
    if (m0 !== 0x0a324655 || m1 !== 0x9e5d5157) continue;
    const addr = data.readUInt32LE(off + 12), size = data.readUInt32LE(off + 16);
    const a = addr - 0x10000000;
    if (a >= 0 && a + size <= FLASH_BYTES) flash.set(data.subarray(off + 32, off + 32 + size), a);
  }
  return flash;
})();

// The ROM's function table: code ('R','E') -> thumb address.
function romFunctions(rom) {
  const bytes = new Uint8Array(rom.buffer);
  const u16 = (a) => bytes[a] | (bytes[a + 1] << 8);
  const out = {};
  for (let p = u16(0x14); u16(p) !== 0; p += 4) {
    const code = u16(p);
    out[String.fromCharCode(code & 0xff, code >> 8)] = u16(p + 2);
  }
  return out;
}

const ROM_FN = romFunctions(bootrom);
const BKPT_ERASE = 0x51, BKPT_PROGRAM = 0x52;

function patchedBootrom() {
  const rom = new Uint32Array(bootrom);
  const put16 = (addr, v) => {
    const a = addr & ~1, w = a >> 2;
    rom[w] = a & 2 ? (rom[w] & 0xffff) | (v << 16) : (rom[w] & 0xffff0000) | v;
  };
  put16(ROM_FN.RE, 0xbe00 | BKPT_ERASE);
  put16(ROM_FN.RP, 0xbe00 | BKPT_PROGRAM);
  for (const k of ["IF", "EX", "FC", "CX"]) put16(ROM_FN[k], 0x4770); // bx lr
  return rom;
}
const ROM = patchedBootrom();

// ---------------------------------------------------------------- PL011 model
const DR = 0x0, RSR = 0x4, FR = 0x18, IBRD = 0x24, FBRD = 0x28, LCR_H = 0x2c, CR = 0x30,
  IFLS = 0x34, IMSC = 0x38, RIS = 0x3c, MIS = 0x40, ICR = 0x44, DMACR = 0x48;
const RXI = 1 << 4, TXI = 1 << 5, RTI = 1 << 6;
const LEVELS = [4, 8, 16, 24, 28];

class PacedUart extends BasePeripheral {
  constructor(board, mcu, name, irq) {
    super(mcu, name);
    this.board = board;
    this.irq = irq;
    this.ibrd = 0; this.fbrd = 0; this.lcr = 0; this.cr = 0x300; this.ifls = 0x12;
    this.imsc = 0; this.ris = 0;
    this.tx = []; this.shifting = false;
    this.rx = []; this.rxOverrun = 0;
    this.txAlarm = mcu.clock.createAlarm(() => this.shiftDone());
    this.rtAlarm = mcu.clock.createAlarm(() => this.rxTimeout());
  }
  clkPeriChanged() {}
  get depth() { return this.lcr & 0x10 ? 32 : 1; }
  get bitNs() {
    const div = this.ibrd + this.fbrd / 64;
    return div ? (16 * div * 1e9) / this.rp2040.clkPeri : 0;
  }
  get frameBits() {
    const l = this.lcr;
    return 1 + (5 + ((l >> 5) & 3)) + (l & 2 ? 1 : 0) + (l & 8 ? 2 : 1);
  }
  get byteNs() { return this.bitNs * this.frameBits; }
  update() { this.rp2040.setInterrupt(this.irq, !!(this.ris & this.imsc)); }
  startNext() {
    const before = this.tx.length;
    const v = this.tx.shift();
    this.shifting = true;
    const ns = this.byteNs;
    this.board.txStart(v, ns);
    this.txAlarm.schedule(ns);
    const lvl = LEVELS[this.ifls & 7] ?? 16;
    if (before > lvl && this.tx.length <= lvl) { this.ris |= TXI; this.update(); }
    else if (this.depth === 1) { this.ris |= TXI; this.update(); }
  }
  shiftDone() {
    this.shifting = false;
    this.board.txEnd();
    if (this.tx.length) this.startNext();
  }
  receive(v) {
    if (!(this.cr & 1) || !(this.cr & 0x200)) return;
    if (this.rx.length >= this.depth) { this.rxOverrun++; return; }
    this.rx.push(v);
    const lvl = LEVELS[(this.ifls >> 3) & 7] ?? 16;
    if (this.rx.length >= (this.depth === 1 ? 1 : lvl)) this.ris |= RXI;
    if (this.bitNs) this.rtAlarm.schedule(32 * this.bitNs);
    this.update();
  }
  rxTimeout() {
    if (this.rx.length) { this.ris |= RTI; this.update(); }
  }
  readUint32(offset) {
    switch (offset) {
      case DR: {
        const v = this.rx.length ? this.rx.shift() : 0;
        const lvl = LEVELS[(this.ifls >> 3) & 7] ?? 16;
        if (this.rx.length < lvl) this.ris &= ~RXI;
        if (!this.rx.length) this.ris &= ~RTI;
        this.update();
        return v;
      }
      case RSR: return 0;
      case FR: {
        const n = this.tx.length;
        return (n === 0 ? 0x80 : 0) | (this.rx.length >= this.depth ? 0x40 : 0) |
          (n >= this.depth ? 0x20 : 0) | (this.rx.length === 0 ? 0x10 : 0) |
          (n || this.shifting ? 0x08 : 0);
      }
      case IBRD: return this.ibrd;
      case FBRD: return this.fbrd;
      case LCR_H: return this.lcr;
      case CR: return this.cr;
      case IFLS: return this.ifls;
      case IMSC: return this.imsc;
      case RIS: return this.ris;
      case MIS: return this.ris & this.imsc;
      case DMACR: return 0;
      case 0xfe0: return 0x11;
      case 0xfe4: return 0x10;
      case 0xfe8: return 0x34;
      case 0xfec: return 0x00;
      case 0xff0: return 0x0d;
      case 0xff4: return 0xf0;
      case 0xff8: return 0x05;
      case 0xffc: return 0xb1;
    }
    return 0;
  }
  writeUint32(offset, value) {
    switch (offset) {
      case DR:
        if (!(this.cr & 1) || !(this.cr & 0x100)) return;
        if (this.tx.length >= this.depth) return; // overflow: the PL011 drops it
        this.tx.push(value & 0xff);
        {
          const lvl = LEVELS[this.ifls & 7] ?? 16;
          if (this.tx.length > lvl) { this.ris &= ~TXI; this.update(); }
        }
        if (!this.shifting) this.startNext();
        break;
      case RSR: break;
      case IBRD: this.ibrd = value & 0xffff; break;
      case FBRD: this.fbrd = value & 0x3f; break;
      case LCR_H: this.lcr = value & 0xff; break;
      case CR: this.cr = value & 0xffff; break;
      case IFLS: this.ifls = value & 0x3f; break;
      case IMSC: this.imsc = value & 0x7ff; this.update(); break;
      case ICR: this.ris &= ~this.rawWriteValue; this.update(); break;
      case DMACR: break;
    }
  }
}

// ---------------------------------------------------------------- world
const S = {
  boards: [], t: 0, quantumUs: 20, spt: 1600, homeWidth: 22, record: false, echo: false,
  optics: { beam_rad: 0.0105, ambient: 400, noise: 2, saturation: 4095, flicker: 0,
    flicker_hz: 100, pwm: 0, pwm_duty: 0.2, pwm_hz: 1000 },
  ev: [], hostRx: [], counters: {}, drivers: [], hostFree: 0, hostQueue: [],
};

function count(k, n = 1) { S.counters[k] = (S.counters[k] || 0) + n; }
function rec(t, b, kind, v) { if (S.record) S.ev.push([Math.round(t * 1000) / 1000, b, kind, v]); }

// xorshift128+ seeded, Box-Muller
function rng(seed) {
  let a = (seed ^ 0x9e3779b9) >>> 0 || 1, b = (seed * 2654435761) >>> 0 || 2;
  let spare = null;
  const u = () => {
    a ^= a << 13; a >>>= 0; a ^= a >>> 17; a ^= a << 5; a >>>= 0;
    b = (b + 0x6d2b79f5) >>> 0;
    return (((a ^ b) >>> 0) + 0.5) / 4294967296;
  };
  return {
    u,
    normal() {
      if (spare !== null) { const s = spare; spare = null; return s; }
      const r = Math.sqrt(-2 * Math.log(u())), th = 2 * Math.PI * u();
      spare = r * Math.sin(th);
      return r * Math.cos(th);
    },
  };
}

const TWO_PI = 2 * Math.PI;
function wrapPi(a) { return ((a + Math.PI) % TWO_PI + TWO_PI) % TWO_PI - Math.PI; }

// The ambient light at world µs t (counts, noise-free): SimBoard._light's flicker and PWM.
function ambientAt(t) {
  const o = S.optics;
  let x = o.ambient;
  const s = t * 1e-6;
  if (o.flicker) x += o.flicker * Math.sin(TWO_PI * o.flicker_hz * s);
  if (o.pwm) {
    const ph = s * o.pwm_hz;
    if (ph - Math.floor(ph) < o.pwm_duty) x += o.pwm;
  }
  return x;
}

// Transmissions on the line: {src, start, end, byte, clean} (src -1: host). A node drives the
// line from its DE rise to its DE fall ({src, start, end: Infinity while high}).
function overlapDrivers(src, t0, t1) {
  const out = [];
  for (const d of S.drivers) if (d.src !== src && d.start < t1 && d.end > t0) out.push(d.src);
  return out;
}
function ownDrive(src, t0, t1) {
  for (const d of S.drivers) if (d.src === src && d.start < t1 && d.end > t0) return true;
  return false;
}
function pruneDrivers() {
  const h = S.t - 5000;
  if (S.drivers.length > 64) S.drivers = S.drivers.filter((d) => d.end > h);
}

class Board {
  constructor(index, spec) {
    this.index = index;
    this.seed = spec.seed ?? index;
    this.noise = rng(this.seed * 7919 + 17);
    this.garble = rng(this.seed * 104729 + 5);
    this.rotor = spec.rotor ?? 0;
    this.flash = new Uint8Array(FLASH_BYTES).fill(0xff);
    this.flash.set(uf2Flash);
    if (spec.flash) this.flash.set(new Uint8Array(readFileSync(spec.flash)).subarray(0, FLASH_BYTES));
    this.target = []; // [t_us, angle, amp] sorted
    this.tIdx = 0;
    this.cdcIn = [];
    this.cdcOut = [];
    this.boots = 0;
    this.steps = 0;
    this.lastByte = null;
    this.boot(0);
  }

  boot(tWorld) {
    const mcu = new RP2040();
    mcu.logger = new ConsoleLogger(LogLevel.Error, true);
    mcu.loadBootrom(ROM);
    const fl = new Uint8Array(mcu.flash.buffer, 0, FLASH_BYTES);
    fl.set(this.flash);
    this.flash = fl; // the emulator's own memory from now on (kept across resets)
    mcu.onBreak = (code) => this.onBreak(code);
    const u = new PacedUart(this, mcu, "UART0", 20);
    mcu.uart[0] = u;
    mcu.peripherals[0x40034] = u;
    this.uart = u;
    const wd = mcu.peripherals[0x40058];
    wd.onWatchdogTrigger = () => {
      // stop it: its periodic alarm would fire again at once, forever, inside clock.tick
      wd.alarm.enable = false;
      wd.timer.enable = false;
      this.resetPending = true;
      // an idle core (WFI) would not reach the check after an instruction: wake it
      mcu.core.waiting = false;
    };
    mcu.adc.onADCRead = (ch) => {
      mcu.adc.currentChannel = ch;
      if (ch === ADC_CH) mcu.adc.channelValues[ADC_CH] = this.sample();
      mcu.adc.sampleAlarm.schedule(mcu.adc.sampleTime * 1000);
    };
    const g = mcu.gpio;
    this.de = 0; this.led = 0; this.dir = 0; this.en = 1;
    this.driver = null;
    g[PIN.de].addListener((v) => this.setDE(v === 1 ? 1 : 0));
    g[PIN.led].addListener((v) => {
      const l = v === 1 ? 1 : 0;
      if (l !== this.led) rec(this.now, this.index, "L", l);
      this.led = l;
    });
    g[PIN.dir].addListener((v) => { this.dir = v === 1 ? 1 : 0; });
    g[PIN.en].addListener((v) => { this.en = v === 0 ? 0 : 1; });
    g[PIN.step].addListener((v, old) => { if (v === 1 && old !== 1) this.onStep(); });
    this.cdc = new USBCDC(mcu.usbCtrl);
    this.cdcReady = false;
    this.cdc.onDeviceConnected = () => { this.cdcReady = true; };
    this.cdc.onSerialData = (buf) => { for (const b of buf) this.cdcOut.push(b); };
    // the PIO timing model (see the header): no JS-timer runs of the PIO
    this.pioT = null;
    this.pioNextNs = Infinity;
    for (const pio of mcu.pio) {
      pio.run = () => {};
      const w = pio.writeUint32.bind(pio);
      pio.writeUint32 = (o, v) => {
        w(o, v);
        this.pioNextNs = 0;
        // rp2040js keeps 4-word FIFOs: SHIFTCTRL.FJOIN_TX (bit 30) makes the TX FIFO 8 deep
        // on silicon (and the RX FIFO 0; RX join, bit 31, is not modelled)
        for (const sm of pio.machines) {
          const want = sm.shiftCtrl & (1 << 30) ? 8 : 4;
          if (sm.txFIFO.size !== want) {
            const f = new sm.txFIFO.constructor(want);
            while (!sm.txFIFO.empty && f.itemCount < want) f.push(sm.txFIFO.pull());
            sm.txFIFO = f;
          }
        }
      };
      for (const sm of pio.machines) sm._ready = -1;
    }
    this.mcu = mcu;
    this.t0 = tWorld;
    this.resetPending = false;
    this.boots++;
    this.updateHome();
    mcu.core.PC = 0x10000000;
    rec(tWorld, this.index, "X", this.boots);
  }

  get now() { return this.t0 + (this.pioT !== null ? this.pioT : this.mcu.clock.nanos) / 1000; }

  // --- the PIO timing model: run each enabled state machine up to the emulated now
  pioTick() {
    const now = this.mcu.clock.nanosCounter;
    let next = Infinity;
    for (const pio of this.mcu.pio) {
      for (const sm of pio.machines) {
        if (!sm.enabled) { sm._ready = -1; continue; }
        const div = (sm.clockDivInt || 65536) + sm.clockDivFrac / 256;
        const clkNs = div * 1e9 / 125e6;
        if (sm._ready < 0) sm._ready = now;
        while (sm._ready <= now) {
          this.pioT = sm._ready;
          const op = pio.instructions[sm.pc];
          if (!sm.waiting && !sm.execValid && (op & 0xe000) === 0 && ((op >> 5) & 7) === 2 &&
              ((op >> 8) & 0x1f) === 0 && (op & 0x1f) === sm.pc) {
            const n = (sm.x >>> 0) + 1; // jmp x-- to itself: x + 1 clocks, then fall through
            sm.x = 0xffffffff;
            sm.nextPC();
            sm._ready += n * clkNs;
            continue;
          }
          const c0 = sm.cycles;
          sm.step();
          pio.checkChangedPins();
          const used = sm.cycles - c0;
          sm._ready += (used > 0 ? used : 1) * clkNs;
          if (sm.waiting) count("pio_stall_clocks");
        }
        if (sm._ready < next) next = sm._ready;
      }
    }
    this.pioT = null;
    this.pioNextNs = next;
  }

  onBreak(code) {
    const core = this.mcu.core;
    const r = core.registers;
    if (code === BKPT_ERASE) {
      const a = r[0] >>> 0, n = r[1] >>> 0;
      if (a + n <= FLASH_BYTES) this.flash.fill(0xff, a, a + n);
      count("flash_erase_bytes", n);
    } else if (code === BKPT_PROGRAM) {
      const a = r[0] >>> 0, src = r[1] >>> 0, n = r[2] >>> 0;
      for (let i = 0; i < n && a + i < FLASH_BYTES; i++) this.flash[a + i] &= this.mcu.readUint8(src + i);
      count("flash_program_bytes", n);
    } else {
      count("bkpt");
      return;
    }
    core.PC = core.LR & ~1;
  }

  // --- pins
  setDE(v) {
    if (v === this.de) return;
    const t = this.now;
    this.de = v;
    rec(t, this.index, "D", v);
    if (v) {
      this.driver = { src: this.index, start: t, end: Infinity };
      S.drivers.push(this.driver);
    } else if (this.driver) {
      this.driver.end = t;
      this.driver = null;
    }
  }
  onStep() {
    if (this.en !== 0) return;
    this.rotor += this.dir ? 1 : -1;
    this.steps++;
    rec(this.now, this.index, "S", this.rotor);
    this.updateHome();
  }
  updateHome() {
    const p = ((this.rotor % S.spt) + S.spt) % S.spt;
    this.mcu.gpio[PIN.home].setInputValue(p >= S.homeWidth);
  }
  signal(t) {
    const pts = this.target;
    if (!pts.length) return 0;
    let i = this.tIdx;
    while (i + 1 < pts.length && pts[i + 1][0] <= t) i++;
    while (i > 0 && pts[i][0] > t) i--;
    this.tIdx = i;
    const p0 = pts[i];
    let ang = p0[1], amp = p0[2];
    if (i + 1 < pts.length && t > p0[0]) {
      const p1 = pts[i + 1];
      if (p0[2] > 0 && p1[2] > 0) {
        const f = (t - p0[0]) / (p1[0] - p0[0]);
        ang = p0[1] + wrapPi(p1[1] - p0[1]) * f;
        amp = p0[2] + (p1[2] - p0[2]) * f;
      }
    }
    if (amp <= 0) return 0;
    const beam = S.optics.beam_rad;
    const d = wrapPi(this.rotor * TWO_PI / S.spt - ang);
    if (d > 7 * beam || d < -7 * beam) return 0;
    return amp * Math.exp(-d * d / (2 * beam * beam));
  }
  sample() {
    const o = S.optics;
    const t = this.now;
    let x = ambientAt(t) + o.noise * this.noise.normal();
    if (this.led) x += this.signal(t);
    if (x > o.saturation) x = o.saturation;
    let c = Math.floor(x + 0.5);
    if (c < 0) c = 0; else if (c > 4095) c = 4095;
    count("adc_reads");
    rec(t, this.index, "A", c);
    return c;
  }

  // --- UART <-> bus
  txStart(v, ns) {
    const t = this.now, end = t + ns / 1000;
    rec(t, this.index, "T", v);
    this.lastByte = { src: this.index, start: t, end, byte: v, de: this.de };
    count("node_bytes");
    if (!this.de) { count("tx_without_de"); return; }
    const b = this.lastByte;
    for (const o of S.boards) if (o !== this) o.scheduleRx(b);
    S.pending.push(b);
  }
  txEnd() {
    rec(this.now, this.index, "E", 0);
    if (this.lastByte && this.lastByte.de && !this.de) { this.lastByte.cut = true; }
  }
  scheduleRx(b) {
    const dtNs = (b.end - this.now) * 1000;
    const alarm = this.mcu.clock.createAlarm(() => this.deliver(b));
    alarm.schedule(Math.max(0, dtNs));
  }
  deliver(b) {
    if (this.resetPending) return;
    // deaf while our own DE is (or was, during the byte) high
    if (this.de || ownDrive(this.index, b.start, b.end)) { count("deaf_bytes"); return; }
    const others = overlapDrivers(b.src, b.start, b.end);
    let v = b.byte;
    if (others.length || b.cut) v ^= 1 + Math.floor(this.garble.u() * 255);
    rec(this.now, this.index, "R", v);
    this.uart.receive(v);
  }

  // --- run to world µs t
  runTo(t) {
    const mcu = this.mcu, core = mcu.core, clock = mcu.clock;
    let target = (t - this.t0) * 1000;
    while (clock.nanosCounter < target) {
      if (clock.nanosCounter >= this.pioNextNs) this.pioTick();
      if (core.waiting) {
        let dn = clock.nextAlarm ? clock.nextAlarm.nanos - clock.nanosCounter : Infinity;
        const dp = this.pioNextNs - clock.nanosCounter;
        if (dp < dn) dn = dp;
        if (clock.nanosCounter + dn > target) { clock.tick(target - clock.nanosCounter); break; }
        if (dn < 8) dn = 8; // an alarm due now (or late) must not stall emulated time
        clock.tick(dn);
      } else {
        if (this.profNs && clock.nanosCounter >= this.profNext) {
          // a diagnostic ("prof" op): where the core is, every profNs of running time
          this.profNext = clock.nanosCounter + this.profNs;
          this.prof.push(Math.round(this.t0 * 1000 + clock.nanosCounter) / 1000, core.PC >>> 0,
                         core.LR >>> 0);
          const pc = core.PC >>> 0;
          if (this.profStack && pc >= this.profStack[0] && pc < this.profStack[1]) {
            const sp = core.SP >>> 0, w = [];
            for (let k = 0; k < 48; k++) w.push(this.mcu.readUint32(sp + 4 * k) >>> 0);
            // gc_alloc's frame, m_malloc's, then fun_bc_call's: its fun object (a diagnostic
            // for this image only: the offsets are those of the v1.27.0 RPI_PICO build)
            const fun = w[17];
            if (fun >= 0x20000000 && fun < 0x20042000) {
              const bc = this.mcu.readUint32(fun + 12) >>> 0;
              for (let k = 0; k < 16; k++) w.push(bc >= 0x20000000 && bc < 0x20042000 ? this.mcu.readUint32(bc + 4 * k) >>> 0 : 0);
            }
            this.profStacks.push(pc, w);
          }
        }
        clock.tick(core.executeInstruction() * 8);
      }
      if (this.resetPending) {
        this.reboot(this.t0 + clock.nanosCounter / 1000);
        return this.runTo(t);
      }
    }
  }
  reboot(tWorld) {
    count("resets");
    if (this.driver) { this.driver.end = tWorld; this.driver = null; }
    if (this.de) rec(tWorld, this.index, "D", 0);
    this.cdcIn.length = 0;
    this.boot(tWorld);
  }
  feedCdc() {
    if (!this.cdcReady || !this.cdcIn.length) return;
    const f = this.cdc.txFIFO;
    while (this.cdcIn.length && f.itemCount < f.size - 8) this.cdc.sendSerialByte(this.cdcIn.shift());
  }
}

// Bytes from nodes: when a byte's end has passed on every board, resolve it (collisions
// with any other driver over its whole time) and hand it to the host.
S.pending = [];
S.collidingPairs = new Set();
function resolvePending() {
  const keep = [];
  for (const b of S.pending) {
    if (b.end > S.t) { keep.push(b); continue; }
    const others = overlapDrivers(b.src, b.start, b.end);
    let v = b.byte;
    if (others.length || b.cut) {
      count("collided_bytes");
      for (const o of others) {
        const key = `${Math.min(o, b.src)}:${Math.max(o, b.src)}`;
        if (!S.collidingPairs.has(key)) { S.collidingPairs.add(key); count(o === -1 || b.src === -1 ? "host_collisions" : "collisions"); }
      }
      if (b.cut) count("de_cut_bytes");
      v ^= 0x5a;
    } else if (b.src >= 0) {
      for (const k of [...S.collidingPairs]) if (k.includes(`${b.src}`)) S.collidingPairs.delete(k);
    }
    if (b.src >= 0) S.hostRx.push([Math.round(b.end * 1000) / 1000, v]);
    else if (S.echo) S.hostRx.push([Math.round(b.end * 1000) / 1000, v]);
  }
  S.pending = keep;
}

function hostWrite(bytes) {
  const bus = S.boards[0] ? S.boards[0].uart : null;
  // the host talks at the bus's configured rate (the nodes' baud as the harness was told)
  const byteUs = S.hostByteUs;
  let t = Math.max(S.t, S.hostFree);
  for (const v of bytes) {
    const b = { src: -1, start: t, end: t + byteUs, byte: v };
    S.drivers.push({ src: -1, start: t, end: t + byteUs });
    rec(t, -1, "H", v);
    rec(t + byteUs, -1, "h", v);
    for (const o of S.boards) o.scheduleRx(b);
    S.pending.push(b);
    t += byteUs;
  }
  S.hostFree = t;
  count("host_bytes", bytes.length);
  void bus;
}

function run(t) {
  const q = S.quantumUs;
  while (S.t < t) {
    const next = Math.min(S.t + q, t);
    for (const b of S.boards) { b.feedCdc(); b.runTo(next); }
    S.t = next;
    if (S.pending.length) resolvePending();
    pruneDrivers();
  }
}

function hex(arr) { return Buffer.from(arr).toString("hex"); }

function handle(cmd) {
  switch (cmd.op) {
    case "init": {
      S.spt = cmd.spt ?? 1600;
      S.homeWidth = cmd.home_width ?? Math.max(2, Math.floor(S.spt / 72));
      Object.assign(S.optics, cmd.optics || {});
      S.quantumUs = cmd.quantum_us ?? 20;
      S.record = !!cmd.record;
      S.echo = !!cmd.echo;
      S.hostByteUs = cmd.host_byte_us ?? 10e6 / 115200;
      S.boards = cmd.boards.map((spec, i) => new Board(i, spec));
      return { ok: true, rom: ROM_FN };
    }
    case "target": {
      const b = S.boards[cmd.board];
      const h = S.t - 10000;
      let k = 0;
      while (k + 2 < b.target.length && b.target[k + 1][0] < h) k++;
      if (k) { b.target.splice(0, k); b.tIdx = 0; }
      for (const p of cmd.pts) b.target.push(p);
      return { ok: true };
    }
    case "host": hostWrite(Buffer.from(cmd.data, "hex")); return { ok: true, free: S.hostFree };
    case "cdc": {
      const b = S.boards[cmd.board];
      for (const v of Buffer.from(cmd.data, "hex")) b.cdcIn.push(v);
      return { ok: true };
    }
    case "run": {
      run(cmd.t);
      const cdc = {};
      S.boards.forEach((b, i) => { if (b.cdcOut.length) { cdc[i] = hex(b.cdcOut); b.cdcOut.length = 0; } });
      const out = { t: S.t, host: S.hostRx, cdc, c: S.counters, boots: S.boards.map((b) => b.boots) };
      if (S.record) { out.ev = S.ev; S.ev = []; }
      S.hostRx = [];
      return out;
    }
    case "dump": {
      writeFileSync(cmd.path, S.boards[cmd.board].flash);
      return { ok: true };
    }
    case "reset": {
      const b = S.boards[cmd.board];
      b.reboot(S.t);
      return { ok: true };
    }
    case "state": {
      const b = S.boards[cmd.board];
      return {
        rotor: b.rotor, steps: b.steps, de: b.de, led: b.led, en: b.en, dir: b.dir,
        t0: b.t0, boots: b.boots, baud: b.uart.bitNs ? Math.round(1e9 / b.uart.bitNs) : 0,
        byte_us: b.uart.byteNs / 1000, cdc_ready: b.cdcReady, rx_overrun: b.uart.rxOverrun,
        now: b.now,
      };
    }
    case "signal": {  // the noise-free LED return of board i at rotor steps r, world µs t
      const b = S.boards[cmd.board];
      const keep = b.rotor;
      b.rotor = cmd.rotor;
      const v = b.signal(cmd.t);
      b.rotor = keep;
      return { v };
    }
    case "prof": {  // {"op":"prof","board":i,"ns":N}: sample PC/LR every N ns run (0: off);
      // returns the samples since the last call as [t_us, pc, lr, ...]
      const b = S.boards[cmd.board];
      const out = b.prof || [];
      const stacks = b.profStacks || [];
      b.prof = [];
      b.profStacks = [];
      b.profStack = cmd.stack || null;  // [lo, hi): PCs whose stack (48 words) is kept too
      b.profNs = cmd.ns || 0;
      b.profNext = 0;
      return { samples: out, stacks };
    }
    case "light": Object.assign(S.optics, cmd.optics || {}); return { ok: true };
    case "ambient": return { v: ambientAt(cmd.t) };
    case "quit": process.exit(0);
  }
  return { error: `unknown op ${cmd.op}` };
}

const rl = readline.createInterface({ input: process.stdin });
rl.on("line", (line) => {
  let out;
  try {
    out = handle(JSON.parse(line));
  } catch (e) {
    out = { error: String(e && e.stack ? e.stack : e) };
  }
  process.stdout.write(JSON.stringify(out) + "\n");
});
rl.on("close", () => process.exit(0));
process.stdout.write(JSON.stringify({ ready: true, rom: ROM_FN }) + "\n");
