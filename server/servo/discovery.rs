//! Finding the hardware: serial ports with their USB identity (read from /sys, no libudev), and
//! Dynamixel servos on a port by pinging every ID at the common baud rates.

use super::bus::{Bus, SerialPort};
use super::mx64;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A serial port as the system lists it.
#[derive(Clone, Debug, PartialEq)]
pub struct PortInfo {
    pub path: String,
    /// USB vendor and product id, for USB adapters.
    pub usb: Option<(u16, u16)>,
    pub product: Option<String>,
    /// The FTDI latency timer, ms (FTDI adapters like the U2D2 only).
    pub latency_timer_ms: Option<u64>,
}

impl PortInfo {
    /// A short description: "/dev/ttyUSB0  0403:6014 USB <-> Serial Converter  latency 1 ms".
    pub fn describe(&self) -> String {
        let mut s = self.path.clone();
        if let Some((v, p)) = self.usb {
            s += &format!("  {v:04x}:{p:04x}");
            if (v, p) == (0x0403, 0x6014) {
                s += " (U2D2 / FTDI FT232H)";
            }
        }
        if let Some(name) = &self.product {
            s += &format!("  {name}");
        }
        match self.latency_timer_ms {
            Some(1) => s += "  latency timer 1 ms (good)",
            Some(ms) => s += &format!("  latency timer {ms} ms: set it to 1 ms (deploy/99-u2d2.rules)"),
            None => {}
        }
        s
    }
}

fn read_trim(p: &Path) -> Option<String> {
    std::fs::read_to_string(p).ok().map(|s| s.trim().to_string())
}

/// The FTDI latency timer of serial device `tty` (e.g. `ttyUSB0`), ms, from `sys` (normally
/// `/sys`); `None` for ports without one (not FTDI, or a pty).
pub fn latency_timer_ms(sys: &Path, tty: &str) -> Option<u64> {
    read_trim(&sys.join("bus/usb-serial/devices").join(tty).join("latency_timer")).and_then(|s| s.parse().ok())
}

/// USB serial ports (ttyUSB*, ttyACM*) found under `sys` (normally `/sys`).
pub fn serial_ports_in(sys: &Path) -> Vec<PortInfo> {
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir(sys.join("class/tty")) else { return out };
    let mut names: Vec<String> =
        entries.filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    for name in names.into_iter().filter(|n| n.starts_with("ttyUSB") || n.starts_with("ttyACM")) {
        let device = sys.join("class/tty").join(&name).join("device");
        let mut usb = None;
        let mut product = None;
        // Walk up from the interface to the USB device, which holds idVendor/idProduct.
        let mut dir: Option<PathBuf> = std::fs::canonicalize(&device).ok();
        while let Some(d) = dir {
            if let (Some(v), Some(p)) = (read_trim(&d.join("idVendor")), read_trim(&d.join("idProduct"))) {
                usb = u16::from_str_radix(&v, 16).ok().zip(u16::from_str_radix(&p, 16).ok());
                product = read_trim(&d.join("product"));
                break;
            }
            dir = d.parent().filter(|p| p.starts_with(sys) || p.starts_with("/sys")).map(Path::to_path_buf);
        }
        let latency_timer_ms = latency_timer_ms(sys, &name);
        out.push(PortInfo { path: format!("/dev/{name}"), usb, product, latency_timer_ms });
    }
    out
}

/// A servo that answered a PING.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FoundServo {
    pub baud: u32,
    pub id: u8,
    pub model: u16,
    pub firmware: u8,
}

impl FoundServo {
    pub fn describe(&self) -> String {
        let what = match self.model {
            mx64::MODEL_NUMBER => "MX-64(2.0)".to_string(),
            mx64::MODEL_NUMBER_PROTOCOL_1 => {
                "MX-64 with Protocol 1.0 firmware: flash 2.0 with DYNAMIXEL Wizard 2.0".into()
            }
            m => format!("model {m}"),
        };
        format!("ID {} at {} baud: {what}, firmware {}", self.id, self.baud, self.firmware)
    }
}

/// The baud rates a scan tries: the factory 57600 and the fast ones a finger uses.
pub const SCAN_BAUDS: [u32; 5] = [57_600, 1_000_000, 2_000_000, 3_000_000, 4_000_000];

/// Pings IDs 0–252 at each of `bauds` on `path`; `progress(baud, id)` is called before each ping.
pub fn scan(
    path: &str,
    bauds: &[u32],
    latency: Duration,
    mut progress: impl FnMut(u32, u8),
) -> Result<Vec<FoundServo>, super::bus::BusError> {
    let mut found = Vec::new();
    for &baud in bauds {
        let mut bus = Bus::new(SerialPort::open(path, baud)?, latency);
        bus.attempts = 1;
        for id in 0..=252u8 {
            progress(baud, id);
            match bus.ping(id) {
                Ok((model, firmware)) => found.push(FoundServo { baud, id, model, firmware }),
                Err(super::bus::BusError::Io { port, reason }) => {
                    return Err(super::bus::BusError::Io { port, reason })
                }
                Err(_) => {}
            }
        }
    }
    Ok(found)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_usb_identity_and_latency_from_sysfs() {
        let sys = tempfile::tempdir().unwrap();
        let root = sys.path();
        let usbdev = root.join("devices/pci0000:00/usb1/1-2");
        let iface = usbdev.join("1-2:1.0/ttyUSB0");
        std::fs::create_dir_all(&iface).unwrap();
        std::fs::write(usbdev.join("idVendor"), "0403\n").unwrap();
        std::fs::write(usbdev.join("idProduct"), "6014\n").unwrap();
        std::fs::write(usbdev.join("product"), "USB <-> Serial Converter\n").unwrap();
        std::fs::create_dir_all(root.join("class/tty/ttyUSB0")).unwrap();
        std::os::unix::fs::symlink(&iface, root.join("class/tty/ttyUSB0/device")).unwrap();
        std::fs::create_dir_all(root.join("class/tty/ttyS0")).unwrap();
        std::fs::create_dir_all(root.join("bus/usb-serial/devices/ttyUSB0")).unwrap();
        std::fs::write(root.join("bus/usb-serial/devices/ttyUSB0/latency_timer"), "16\n").unwrap();
        let ports = serial_ports_in(root);
        assert_eq!(ports.len(), 1, "only USB serial ports: {ports:?}");
        assert_eq!(ports[0].usb, Some((0x0403, 0x6014)));
        assert_eq!(ports[0].latency_timer_ms, Some(16));
        let d = ports[0].describe();
        assert!(d.contains("U2D2") && d.contains("set it to 1 ms"), "{d}");
    }
}
