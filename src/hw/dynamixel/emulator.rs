//! An emulated bus of XM430 motors, for tests and for driving the real driver without hardware.
//!
//! [`Xm430`] keeps a control table in memory with the access rules of the real one (read-only
//! items, EEPROM locked while torque is on, whole-item writes, goal velocity within Velocity
//! Limit, goal registers locked after a Bus Watchdog trip) and turns Goal Velocity into Present
//! Velocity and Present Position as time advances. [`Xm430Bus`] decodes instruction packets from
//! a byte stream and produces the status packets a chain of motors would send, with fault
//! injection ([`Faults`]): corrupted CRCs, noise bytes before replies, silent IDs.
//!
//! Two ways to connect it:
//! - [`EmulatedPort`]: an in-memory [`Port`] that answers synchronously (deterministic, for
//!   unit tests; time comes from a shared [`ManualClock`]).
//! - [`PtyEmulator`]: a thread serving the master side of a pseudo-terminal, so the driver runs
//!   over a real `serialport` file descriptor; [`PtyEmulator::vanish`] closes the master to
//!   simulate the adapter being unplugged.
//!
//! Simplifications (on purpose): velocity follows the goal instantly (no profile, no load), all
//! replies are sent at once (no return-delay time), and only the instructions the driver uses
//! are implemented (others get an Instruction Error).

use std::collections::{BTreeSet, VecDeque};
use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::driver::{Port, PortError};
use super::protocol::{encode_status, ErrorNumber, Instruction, PacketDecoder, StatusError, BROADCAST_ID};
use super::xm430::{self, Access};
use crate::hw::Clock;

/// Size of the emulated control table (everything up to Present Temperature).
const TABLE_LEN: usize = 147;

/// One emulated XM430.
#[derive(Debug, Clone)]
pub struct Xm430 {
    table: Vec<u8>,
    /// Sub-tick position accumulated between updates.
    position_frac: f64,
    last_instruction_s: f64,
}

impl Xm430 {
    /// A motor as it leaves the factory, except for `id`.
    pub fn new(id: u8, model_number: u16, firmware: u8) -> Self {
        let mut m = Self {
            table: vec![0; TABLE_LEN],
            position_frac: 0.0,
            last_instruction_s: 0.0,
        };
        m.put(xm430::ADDR_MODEL_NUMBER, &model_number.to_le_bytes());
        m.put(xm430::ADDR_FIRMWARE_VERSION, &[firmware]);
        m.put(xm430::ADDR_ID, &[id]);
        m.put(xm430::ADDR_BAUD_RATE, &[1]);
        m.put(xm430::ADDR_RETURN_DELAY_TIME, &[250]);
        m.put(xm430::ADDR_OPERATING_MODE, &[xm430::OPERATING_MODE_POSITION]);
        m.put(13, &[2]);
        m.put(31, &[80]);
        m.put(xm430::ADDR_MAX_VOLTAGE_LIMIT, &160u16.to_le_bytes());
        m.put(xm430::ADDR_MIN_VOLTAGE_LIMIT, &95u16.to_le_bytes());
        m.put(36, &885u16.to_le_bytes());
        m.put(38, &1193u16.to_le_bytes());
        m.put(40, &32767u32.to_le_bytes());
        m.put(xm430::ADDR_VELOCITY_LIMIT, &330u32.to_le_bytes());
        m.put(48, &4095u32.to_le_bytes());
        m.put(xm430::ADDR_SHUTDOWN, &[52]);
        m.put(xm430::ADDR_STATUS_RETURN_LEVEL, &[2]);
        m.put(xm430::ADDR_PRESENT_INPUT_VOLTAGE, &120u16.to_le_bytes());
        m.put(xm430::ADDR_PRESENT_TEMPERATURE, &[30]);
        m
    }

    pub fn id(&self) -> u8 {
        self.table[xm430::ADDR_ID as usize]
    }

    fn put(&mut self, address: u16, bytes: &[u8]) {
        let a = address as usize;
        self.table[a..a + bytes.len()].copy_from_slice(bytes);
    }

    fn get_u8(&self, address: u16) -> u8 {
        self.table[address as usize]
    }

    fn get_i32(&self, address: u16) -> i32 {
        let a = address as usize;
        i32::from_le_bytes([self.table[a], self.table[a + 1], self.table[a + 2], self.table[a + 3]])
    }

    pub fn torque_on(&self) -> bool {
        self.get_u8(xm430::ADDR_TORQUE_ENABLE) == 1
    }

    pub fn goal_velocity(&self) -> i32 {
        self.get_i32(xm430::ADDR_GOAL_VELOCITY)
    }

    pub fn present_position(&self) -> i32 {
        self.get_i32(xm430::ADDR_PRESENT_POSITION)
    }

    pub fn operating_mode(&self) -> u8 {
        self.get_u8(xm430::ADDR_OPERATING_MODE)
    }

    /// Bus Watchdog (98) as the signed value the motor reports (-1 = tripped).
    pub fn bus_watchdog(&self) -> i8 {
        self.get_u8(xm430::ADDR_BUS_WATCHDOG) as i8
    }

    pub fn hardware_error(&self) -> u8 {
        self.get_u8(xm430::ADDR_HARDWARE_ERROR_STATUS)
    }

    pub fn set_present_position(&mut self, ticks: i32) {
        self.put(xm430::ADDR_PRESENT_POSITION, &ticks.to_le_bytes());
    }

    pub fn set_input_voltage(&mut self, volts: f64) {
        let units = (volts / xm430::VOLTS_PER_VOLTAGE_UNIT)
            .round()
            .clamp(0.0, u16::MAX as f64) as u16;
        self.put(xm430::ADDR_PRESENT_INPUT_VOLTAGE, &units.to_le_bytes());
    }

    /// What the firmware does on a detected fault: set the bits, drop torque.
    pub fn inject_hardware_error(&mut self, bits: u8) {
        let bits = self.hardware_error() | bits;
        self.put(xm430::ADDR_HARDWARE_ERROR_STATUS, &[bits]);
        self.put(xm430::ADDR_TORQUE_ENABLE, &[0]);
    }

    fn status_error(&self, number: Option<ErrorNumber>) -> StatusError {
        StatusError::new(self.hardware_error() != 0, number)
    }

    pub fn read(&self, address: u16, length: u16) -> Result<Vec<u8>, ErrorNumber> {
        let (a, n) = (address as usize, length as usize);
        if n == 0 || a + n > self.table.len() {
            return Err(ErrorNumber::AccessError);
        }
        Ok(self.table[a..a + n].to_vec())
    }

    /// A write obeying the real table's rules.
    pub fn write(&mut self, address: u16, data: &[u8]) -> Result<(), ErrorNumber> {
        let start = address;
        let end = address as usize + data.len();
        let mut at = start;
        let mut items = Vec::new();
        while (at as usize) < end {
            let item = xm430::item_at(at).ok_or(ErrorNumber::AccessError)?;
            if item.access != Access::ReadWrite || (item.eeprom && self.torque_on()) {
                return Err(ErrorNumber::AccessError);
            }
            if at as usize + item.size as usize > end {
                return Err(ErrorNumber::DataLengthError);
            }
            items.push(*item);
            at += item.size;
        }
        for item in &items {
            let o = (item.address - start) as usize;
            let bytes = &data[o..o + item.size as usize];
            match item.address {
                xm430::ADDR_GOAL_VELOCITY | 100 | 102 | 116 if self.bus_watchdog() == -1 => {
                    return Err(ErrorNumber::DataRangeError)
                }
                xm430::ADDR_GOAL_VELOCITY => {
                    let v = i32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]);
                    let limit = self.get_i32(xm430::ADDR_VELOCITY_LIMIT);
                    if v.abs() > limit {
                        return Err(ErrorNumber::DataLimitError);
                    }
                }
                xm430::ADDR_OPERATING_MODE if ![0, 1, 3, 4, 5, 16].contains(&bytes[0]) => {
                    return Err(ErrorNumber::DataRangeError)
                }
                xm430::ADDR_TORQUE_ENABLE if bytes[0] > 1 => return Err(ErrorNumber::DataRangeError),
                // After a shutdown only a reboot restores torque.
                xm430::ADDR_TORQUE_ENABLE if bytes[0] == 1 && self.hardware_error() != 0 => {
                    return Err(ErrorNumber::ResultFail)
                }
                xm430::ADDR_BUS_WATCHDOG if (bytes[0] as i8) < 0 => return Err(ErrorNumber::DataRangeError),
                _ => {}
            }
        }
        self.put(address, data);
        Ok(())
    }

    /// Resets RAM as the Reboot instruction does; multi-turn position collapses to one turn.
    pub fn reboot(&mut self) {
        let fresh = Xm430::new(
            self.id(),
            self.get_i32(0) as u16,
            self.get_u8(xm430::ADDR_FIRMWARE_VERSION),
        );
        let position = self.present_position().rem_euclid(4096);
        let voltage = self
            .read(xm430::ADDR_PRESENT_INPUT_VOLTAGE, 2)
            .unwrap_or_else(|_| vec![120, 0]);
        let eeprom_end = xm430::ADDR_TORQUE_ENABLE as usize;
        self.table[eeprom_end..].copy_from_slice(&fresh.table[eeprom_end..]);
        self.set_present_position(position);
        self.put(xm430::ADDR_PRESENT_INPUT_VOLTAGE, &voltage);
        self.position_frac = 0.0;
    }

    /// Advances the motor to time `now_s` (velocity, position, bus watchdog).
    pub fn advance(&mut self, dt_s: f64, now_s: f64) {
        let wd = self.bus_watchdog();
        if self.torque_on()
            && wd > 0
            && now_s - self.last_instruction_s > wd as f64 * xm430::MS_PER_BUS_WATCHDOG_UNIT / 1000.0
        {
            self.put(xm430::ADDR_GOAL_VELOCITY, &0i32.to_le_bytes());
            self.put(xm430::ADDR_BUS_WATCHDOG, &[(-1i8) as u8]);
        }
        let moving = self.torque_on() && self.operating_mode() == xm430::OPERATING_MODE_VELOCITY;
        let velocity = if moving { self.goal_velocity() } else { 0 };
        self.put(xm430::ADDR_PRESENT_VELOCITY, &velocity.to_le_bytes());
        let ticks_per_s = velocity as f64 * xm430::RPM_PER_VELOCITY_UNIT / 60.0 * xm430::TICKS_PER_REV;
        self.position_frac += ticks_per_s * dt_s.max(0.0);
        let whole = self.position_frac.trunc();
        self.position_frac -= whole;
        let position = self.present_position().wrapping_add(whole as i64 as i32);
        self.set_present_position(position);
    }
}

/// Faults the emulated line can produce.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    /// IDs that receive and obey but never answer.
    pub silent_ids: BTreeSet<u8>,
    /// Corrupt the CRC of this many upcoming status packets.
    pub corrupt_replies: u32,
    /// Bytes sent before each of the next `noisy_replies` replies.
    pub noise: Vec<u8>,
    pub noisy_replies: u32,
}

/// A chain of emulated motors behind one byte stream.
#[derive(Debug, Clone)]
pub struct Xm430Bus {
    pub motors: Vec<Xm430>,
    pub faults: Faults,
    decoder: PacketDecoder,
    now_s: f64,
    /// Instruction packets received (valid CRC).
    pub instructions_seen: u64,
}

impl Xm430Bus {
    pub fn new(motors: Vec<Xm430>) -> Self {
        Self {
            motors,
            faults: Faults::default(),
            decoder: PacketDecoder::new(),
            now_s: 0.0,
            instructions_seen: 0,
        }
    }

    /// Two XM430-W210 wheels with IDs 1 and 2, firmware 46.
    pub fn wheel_pair() -> Self {
        Self::new(vec![
            Xm430::new(1, xm430::MODEL_XM430_W210, 46),
            Xm430::new(2, xm430::MODEL_XM430_W210, 46),
        ])
    }

    pub fn motor(&self, id: u8) -> Option<&Xm430> {
        self.motors.iter().find(|m| m.id() == id)
    }

    pub fn motor_mut(&mut self, id: u8) -> Option<&mut Xm430> {
        self.motors.iter_mut().find(|m| m.id() == id)
    }

    /// Moves the motors forward to `now_s` (earlier times are ignored).
    pub fn advance_to(&mut self, now_s: f64) {
        let dt = now_s - self.now_s;
        if dt <= 0.0 {
            return;
        }
        self.now_s = now_s;
        for m in &mut self.motors {
            m.advance(dt, now_s);
        }
    }

    /// Takes bytes from the host at `now_s` and returns the bytes the motors send back.
    pub fn receive(&mut self, bytes: &[u8], now_s: f64) -> Vec<u8> {
        self.advance_to(now_s);
        self.decoder.push(bytes);
        let mut out = Vec::new();
        while let Some(packet) = self.decoder.next_packet() {
            if packet.instruction == super::protocol::code::STATUS {
                continue; // another device's reply (or our own echo)
            }
            self.instructions_seen += 1;
            let replies = self.execute(&packet);
            for (id, error, params) in replies {
                if self.faults.silent_ids.contains(&id) {
                    continue;
                }
                let Ok(mut bytes) = encode_status(id, error, &params) else {
                    continue;
                };
                if self.faults.corrupt_replies > 0 {
                    self.faults.corrupt_replies -= 1;
                    let n = bytes.len();
                    bytes[n - 1] ^= 0x5A;
                }
                if self.faults.noisy_replies > 0 {
                    self.faults.noisy_replies -= 1;
                    out.extend_from_slice(&self.faults.noise);
                }
                out.extend_from_slice(&bytes);
            }
        }
        out
    }

    /// Runs one instruction; returns `(id, error, params)` for every status to send.
    fn execute(&mut self, packet: &super::protocol::Packet) -> Vec<(u8, StatusError, Vec<u8>)> {
        let now = self.now_s;
        let target = packet.id;
        let addressed = |m: &Xm430| target == BROADCAST_ID || m.id() == target;
        let inst = match Instruction::from_packet(packet) {
            Ok(i) => i,
            Err(_) => {
                return self
                    .motors
                    .iter_mut()
                    .filter(|m| m.id() == target)
                    .map(|m| {
                        m.last_instruction_s = now;
                        (m.id(), m.status_error(Some(ErrorNumber::InstructionError)), Vec::new())
                    })
                    .collect();
            }
        };
        let mut replies = Vec::new();
        match inst {
            Instruction::Ping => {
                for m in self.motors.iter_mut().filter(|m| addressed(m)) {
                    m.last_instruction_s = now;
                    let mut p = m.table[0..2].to_vec();
                    p.push(m.get_u8(xm430::ADDR_FIRMWARE_VERSION));
                    replies.push((m.id(), m.status_error(None), p));
                }
            }
            Instruction::Read { address, length } => {
                for m in self.motors.iter_mut().filter(|m| addressed(m)) {
                    m.last_instruction_s = now;
                    if target != BROADCAST_ID {
                        match m.read(address, length) {
                            Ok(d) => replies.push((m.id(), m.status_error(None), d)),
                            Err(e) => replies.push((m.id(), m.status_error(Some(e)), Vec::new())),
                        }
                    }
                }
            }
            Instruction::Write { address, data } => {
                for m in self.motors.iter_mut().filter(|m| addressed(m)) {
                    m.last_instruction_s = now;
                    let r = m.write(address, &data);
                    if target != BROADCAST_ID {
                        replies.push((m.id(), m.status_error(r.err()), Vec::new()));
                    }
                }
            }
            Instruction::Reboot => {
                for m in self.motors.iter_mut().filter(|m| addressed(m)) {
                    m.reboot();
                    m.last_instruction_s = now;
                    replies.push((m.id(), m.status_error(None), Vec::new()));
                }
            }
            Instruction::SyncRead { address, length, ids } => {
                for id in ids {
                    if let Some(m) = self.motors.iter_mut().find(|m| m.id() == id) {
                        m.last_instruction_s = now;
                        match m.read(address, length) {
                            Ok(d) => replies.push((id, m.status_error(None), d)),
                            Err(e) => replies.push((id, m.status_error(Some(e)), Vec::new())),
                        }
                    }
                }
            }
            Instruction::SyncWrite { address, data, .. } => {
                for (id, bytes) in data {
                    if let Some(m) = self.motors.iter_mut().find(|m| m.id() == id) {
                        m.last_instruction_s = now;
                        // Sync Write gets no status: a refused write is silently dropped,
                        // exactly what makes a tripped bus watchdog dangerous to ignore.
                        let _ = m.write(address, &bytes);
                    }
                }
            }
        }
        replies
    }
}

/// A settable clock shared between a test, the emulator and the driver.
#[derive(Debug, Clone, Default)]
pub struct ManualClock(Arc<Mutex<f64>>);

impl ManualClock {
    pub fn new(start_s: f64) -> Self {
        Self(Arc::new(Mutex::new(start_s)))
    }

    pub fn set(&self, now_s: f64) {
        *lock(&self.0) = now_s;
    }

    pub fn advance(&self, dt_s: f64) {
        *lock(&self.0) += dt_s;
    }
}

impl Clock for ManualClock {
    fn now_s(&self) -> f64 {
        *lock(&self.0)
    }
}

/// Locks a mutex, recovering the data if a panicking test thread poisoned it.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// An in-memory [`Port`] wired straight to an [`Xm430Bus`].
pub struct EmulatedPort {
    bus: Arc<Mutex<Xm430Bus>>,
    clock: Box<dyn Clock + Send>,
    rx: VecDeque<u8>,
    unplugged: Arc<AtomicBool>,
}

impl EmulatedPort {
    pub fn new(bus: Arc<Mutex<Xm430Bus>>, clock: Box<dyn Clock + Send>) -> Self {
        Self {
            bus,
            clock,
            rx: VecDeque::new(),
            unplugged: Arc::new(AtomicBool::new(false)),
        }
    }

    /// Set it to make every later I/O fail as if the adapter was unplugged.
    pub fn unplug_switch(&self) -> Arc<AtomicBool> {
        self.unplugged.clone()
    }

    fn check_plugged(&self) -> Result<(), PortError> {
        if self.unplugged.load(Ordering::SeqCst) {
            Err(PortError("emulated adapter unplugged".into()))
        } else {
            Ok(())
        }
    }
}

impl Port for EmulatedPort {
    fn write_bytes(&mut self, bytes: &[u8]) -> Result<(), PortError> {
        self.check_plugged()?;
        let reply = lock(&self.bus).receive(bytes, self.clock.now_s());
        self.rx.extend(reply);
        Ok(())
    }

    fn read_bytes(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, PortError> {
        self.check_plugged()?;
        if self.rx.is_empty() {
            // Nothing will ever arrive unprompted; wait briefly so the caller's deadline passes
            // without a busy loop.
            std::thread::sleep(timeout.min(Duration::from_millis(1)));
            return Ok(0);
        }
        let n = buf.len().min(self.rx.len());
        for (slot, b) in buf.iter_mut().zip(self.rx.drain(..n)) {
            *slot = b;
        }
        Ok(n)
    }

    fn discard_input(&mut self) -> Result<(), PortError> {
        self.check_plugged()?;
        self.rx.clear();
        Ok(())
    }
}

/// The emulator serving the master side of a pseudo-terminal from a thread.
pub struct PtyEmulator {
    bus: Arc<Mutex<Xm430Bus>>,
    stop: Arc<AtomicBool>,
    vanish: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    slave_path: String,
}

impl PtyEmulator {
    /// Creates a pty pair and starts serving `bus` on its master side. Returns the emulator and
    /// the slave end (keep it open while the emulator runs: a pty whose slave is closed by
    /// everyone reports hang-up on the master). The emulator advances the motors in wall time.
    pub fn spawn(bus: Xm430Bus) -> std::io::Result<(PtyEmulator, serialport::TTYPort)> {
        let (mut master, slave) = serialport::TTYPort::pair().map_err(std::io::Error::other)?;
        let slave_path = serialport::SerialPort::name(&slave).unwrap_or_default();
        serialport::SerialPort::set_timeout(&mut master, Duration::from_millis(2)).map_err(std::io::Error::other)?;
        let bus = Arc::new(Mutex::new(bus));
        let stop = Arc::new(AtomicBool::new(false));
        let vanish = Arc::new(AtomicBool::new(false));
        let (b, s, v) = (bus.clone(), stop.clone(), vanish.clone());
        let thread = std::thread::Builder::new()
            .name("xm430-emulator".into())
            .spawn(move || serve(master, b, s, v))?;
        Ok((
            PtyEmulator {
                bus,
                stop,
                vanish,
                thread: Some(thread),
                slave_path,
            },
            slave,
        ))
    }

    /// The slave device path (`/dev/pts/N`), for opening it by name like a real adapter.
    pub fn slave_path(&self) -> &str {
        &self.slave_path
    }

    /// Locked access to the emulated motors and faults.
    pub fn bus(&self) -> MutexGuard<'_, Xm430Bus> {
        lock(&self.bus)
    }

    /// Closes the master side: the "adapter" disappears.
    pub fn vanish(&mut self) {
        self.vanish.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for PtyEmulator {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn serve(mut master: serialport::TTYPort, bus: Arc<Mutex<Xm430Bus>>, stop: Arc<AtomicBool>, vanish: Arc<AtomicBool>) {
    let start = Instant::now();
    let mut buf = [0u8; 512];
    while !stop.load(Ordering::SeqCst) && !vanish.load(Ordering::SeqCst) {
        let now_s = start.elapsed().as_secs_f64();
        match master.read(&mut buf) {
            Ok(n) if n > 0 => {
                let reply = lock(&bus).receive(&buf[..n], now_s);
                if !reply.is_empty() && master.write_all(&reply).is_err() {
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
            Ok(_) => lock(&bus).advance_to(now_s),
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => lock(&bus).advance_to(now_s),
            // No slave open at the moment (hang-up): wait for one.
            Err(_) => {
                lock(&bus).advance_to(now_s);
                std::thread::sleep(Duration::from_millis(2));
            }
        }
    }
    // Dropping `master` here closes it; with `vanish` that is the point.
}

/// What [`emulated_wheel_drive`] returns: the bus, the unplug switch and the drive.
pub type EmulatedWheels = (
    Arc<Mutex<Xm430Bus>>,
    Arc<AtomicBool>,
    super::DynamixelDrive<EmulatedPort>,
);

/// A wheel drive on an emulated wheel pair in memory, with short bus timeouts (5 ms, one retry),
/// for tests of what runs on the drive: the bus (to read the motors' state), the switch that
/// unplugs the port, and the opened drive.
pub fn emulated_wheel_drive(clock: impl Clock + Clone + Send + 'static) -> Result<EmulatedWheels, crate::hw::HwError> {
    let bus = Arc::new(Mutex::new(Xm430Bus::wheel_pair()));
    let port = EmulatedPort::new(bus.clone(), Box::new(clock.clone()));
    let unplug = port.unplug_switch();
    let dxl = super::DynamixelConfig {
        response_timeout_ms: 5.0,
        retries: 1,
        ..Default::default()
    };
    let drive = super::DynamixelDrive::open(port, &dxl, &crate::config::RobotConfig::default(), Box::new(clock))?;
    Ok((bus, unplug, drive))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn write_rules_match_the_real_table() {
        let mut m = Xm430::new(1, xm430::MODEL_XM430_W210, 46);
        assert_eq!(
            m.write(xm430::ADDR_PRESENT_POSITION, &[0; 4]),
            Err(ErrorNumber::AccessError)
        );
        assert_eq!(
            m.write(xm430::ADDR_GOAL_VELOCITY, &[0; 2]),
            Err(ErrorNumber::DataLengthError)
        );
        assert_eq!(
            m.write(xm430::ADDR_GOAL_VELOCITY, &400i32.to_le_bytes()),
            Err(ErrorNumber::DataLimitError)
        );
        m.write(xm430::ADDR_OPERATING_MODE, &[1]).unwrap();
        m.write(xm430::ADDR_TORQUE_ENABLE, &[1]).unwrap();
        assert_eq!(
            m.write(xm430::ADDR_OPERATING_MODE, &[3]),
            Err(ErrorNumber::AccessError),
            "EEPROM locked with torque on"
        );
        m.write(xm430::ADDR_GOAL_VELOCITY, &(-100i32).to_le_bytes()).unwrap();
        assert_eq!(m.goal_velocity(), -100);
    }

    #[test]
    fn velocity_integrates_into_position() {
        let mut m = Xm430::new(1, xm430::MODEL_XM430_W210, 46);
        m.write(xm430::ADDR_OPERATING_MODE, &[1]).unwrap();
        m.write(xm430::ADDR_TORQUE_ENABLE, &[1]).unwrap();
        // 262 units = 60.0 rpm = 1 rev/s = 4096 ticks/s.
        m.write(xm430::ADDR_GOAL_VELOCITY, &262i32.to_le_bytes()).unwrap();
        for i in 1..=10 {
            m.advance(0.1, i as f64 * 0.1);
        }
        let expected = 262.0 * 0.229 / 60.0 * 4096.0;
        assert!(
            (m.present_position() as f64 - expected).abs() <= 1.0,
            "{}",
            m.present_position()
        );
    }

    #[test]
    fn bus_watchdog_trips_and_locks_goals() {
        let mut m = Xm430::new(1, xm430::MODEL_XM430_W210, 46);
        m.write(xm430::ADDR_OPERATING_MODE, &[1]).unwrap();
        m.write(xm430::ADDR_TORQUE_ENABLE, &[1]).unwrap();
        m.write(xm430::ADDR_BUS_WATCHDOG, &[10]).unwrap();
        m.write(xm430::ADDR_GOAL_VELOCITY, &100i32.to_le_bytes()).unwrap();
        m.advance(0.25, 0.25);
        assert_eq!(m.bus_watchdog(), -1);
        assert_eq!(m.goal_velocity(), 0);
        assert_eq!(
            m.write(xm430::ADDR_GOAL_VELOCITY, &50i32.to_le_bytes()),
            Err(ErrorNumber::DataRangeError)
        );
        m.write(xm430::ADDR_BUS_WATCHDOG, &[0]).unwrap();
        m.write(xm430::ADDR_GOAL_VELOCITY, &50i32.to_le_bytes()).unwrap();
    }

    #[test]
    fn bus_answers_the_emanual_ping() {
        let mut bus = Xm430Bus::new(vec![Xm430::new(1, xm430::MODEL_XM430_W210, 38)]);
        let reply = bus.receive(&Instruction::Ping.encode(1).unwrap(), 0.0);
        // e-Manual Protocol 2.0, Ping example 1: XM430-W210, firmware 38.
        assert_eq!(
            reply,
            vec![0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x55, 0x00, 0x06, 0x04, 0x26, 0x65, 0x5D]
        );
    }
}
