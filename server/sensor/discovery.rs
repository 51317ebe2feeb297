//! Finding the GelSight Mini among the V4L2 devices, by name or USB id, never by index: the
//! index changes with plug order. Reads /sys/class/video4linux like the official SDK.
//!
//! Each GelSight Mini makes two nodes (capture + metadata); the capture node is the one whose
//! `index` is 0.

use std::path::{Path, PathBuf};

/// USB vendor:product of the GelSight Mini.
pub const GELSIGHT_MINI_USB_ID: (u16, u16) = (0x0c45, 0x636d);

/// One V4L2 device node as sysfs describes it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VideoDevice {
    /// `/dev/videoN`.
    pub path: PathBuf,
    /// The V4L2 card name, e.g. `GelSight Mini R0B 28DJ-3ENE: Ge`.
    pub name: String,
    /// USB vendor and product id, when the device sits on USB.
    pub usb_id: Option<(u16, u16)>,
    /// 0 for a capture node, 1 for the metadata node of the same camera.
    pub index: u32,
}

impl VideoDevice {
    pub fn is_gelsight(&self) -> bool {
        self.usb_id == Some(GELSIGHT_MINI_USB_ID) || self.name.to_ascii_lowercase().contains("gelsight")
    }
}

/// What the configuration asks for (`[gelsight] device`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Selector {
    /// The first GelSight Mini found (by USB id or name).
    Auto,
    /// A node path such as `/dev/video2` or a `/dev/v4l/by-id/…` link.
    Path(PathBuf),
    /// A USB vendor:product id such as `0c45:636d`.
    UsbId(u16, u16),
    /// A piece of the V4L2 name (case-insensitive), e.g. the sensor's serial `28DJ-3ENE`.
    Name(String),
}

impl Selector {
    pub fn parse(s: &str) -> Selector {
        let s = s.trim();
        if s.is_empty() || s.eq_ignore_ascii_case("auto") {
            return Selector::Auto;
        }
        if s.starts_with('/') {
            return Selector::Path(PathBuf::from(s));
        }
        if let Some((v, p)) = s.split_once(':') {
            if let (Ok(v), Ok(p), 4, 4) = (u16::from_str_radix(v, 16), u16::from_str_radix(p, 16), v.len(), p.len()) {
                return Selector::UsbId(v, p);
            }
        }
        Selector::Name(s.to_string())
    }

    fn matches(&self, d: &VideoDevice) -> bool {
        match self {
            Selector::Auto => d.is_gelsight(),
            Selector::Path(p) => {
                // by-id links resolve to the /dev/videoN node.
                let real = std::fs::canonicalize(p).unwrap_or_else(|_| p.clone());
                d.path == real || d.path == *p
            }
            Selector::UsbId(v, p) => d.usb_id == Some((*v, *p)),
            Selector::Name(n) => d.name.to_ascii_lowercase().contains(&n.to_ascii_lowercase()),
        }
    }
}

fn read_trimmed(p: &Path) -> Option<String> {
    std::fs::read_to_string(p).ok().map(|s| s.trim().to_string())
}

/// The USB ids of the device a sysfs node belongs to: the nearest ancestor of its `device` link
/// that has `idVendor` and `idProduct` (the USB device, above the interface).
fn usb_id(node_dir: &Path) -> Option<(u16, u16)> {
    let mut dir = std::fs::canonicalize(node_dir.join("device")).ok()?;
    for _ in 0..4 {
        let (v, p) = (read_trimmed(&dir.join("idVendor")), read_trimmed(&dir.join("idProduct")));
        if let (Some(v), Some(p)) = (v, p) {
            return Some((u16::from_str_radix(&v, 16).ok()?, u16::from_str_radix(&p, 16).ok()?));
        }
        dir = dir.parent()?.to_path_buf();
    }
    None
}

/// The V4L2 nodes listed under `class_dir` (normally `/sys/class/video4linux`), sorted by path.
pub fn video_devices_in(class_dir: &Path) -> Vec<VideoDevice> {
    let Ok(entries) = std::fs::read_dir(class_dir) else { return Vec::new() };
    let mut found: Vec<VideoDevice> = entries
        .flatten()
        .filter_map(|e| {
            let node = e.file_name().to_string_lossy().to_string();
            if !node.starts_with("video") {
                return None;
            }
            let dir = e.path();
            Some(VideoDevice {
                path: PathBuf::from("/dev").join(&node),
                name: read_trimmed(&dir.join("name")).unwrap_or_default(),
                usb_id: usb_id(&dir),
                index: read_trimmed(&dir.join("index")).and_then(|s| s.parse().ok()).unwrap_or(0),
            })
        })
        .collect();
    found.sort_by(|a, b| a.path.cmp(&b.path));
    found
}

/// The capture node `selector` names among `devices`, or an error that lists what there is.
pub fn find_sensor(devices: &[VideoDevice], selector: &Selector) -> Result<VideoDevice, String> {
    if let Some(d) = devices.iter().find(|d| d.index == 0 && selector.matches(d)) {
        return Ok(d.clone());
    }
    let seen = if devices.is_empty() {
        "no video devices at all".to_string()
    } else {
        devices
            .iter()
            .map(|d| {
                let id = d.usb_id.map(|(v, p)| format!(" [{v:04x}:{p:04x}]")).unwrap_or_default();
                format!("{} \"{}\"{id}", d.path.display(), d.name)
            })
            .collect::<Vec<_>>()
            .join(", ")
    };
    let wanted = match selector {
        Selector::Auto => "a GelSight Mini (USB id 0c45:636d or a name containing \"GelSight\")".to_string(),
        Selector::Path(p) => format!("the capture node {}", p.display()),
        Selector::UsbId(v, p) => format!("a camera with USB id {v:04x}:{p:04x}"),
        Selector::Name(n) => format!("a camera whose name contains \"{n}\""),
    };
    Err(format!("found no {wanted}; present: {seen}. Check the USB cable, or set [gelsight] device"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs;

    /// A sysfs tree like the kernel's: the class entry links to the USB interface, whose parent is
    /// the USB device with the ids.
    fn fake_node(root: &Path, node: &str, name: &str, index: u32, ids: Option<(&str, &str)>) {
        let usb = root.join("devices").join(format!("usb-{node}"));
        let iface = usb.join("1-1:1.0");
        fs::create_dir_all(&iface).unwrap();
        if let Some((v, p)) = ids {
            fs::write(usb.join("idVendor"), format!("{v}\n")).unwrap();
            fs::write(usb.join("idProduct"), format!("{p}\n")).unwrap();
        }
        let class = root.join("class").join(node);
        fs::create_dir_all(&class).unwrap();
        fs::write(class.join("name"), format!("{name}\n")).unwrap();
        fs::write(class.join("index"), format!("{index}\n")).unwrap();
        std::os::unix::fs::symlink(&iface, class.join("device")).unwrap();
    }

    fn sysfs() -> (tempfile::TempDir, Vec<VideoDevice>) {
        let t = tempfile::tempdir().unwrap();
        fake_node(t.path(), "video0", "Integrated Webcam", 0, Some(("0bda", "5520")));
        fake_node(t.path(), "video1", "Integrated Webcam", 1, Some(("0bda", "5520")));
        fake_node(t.path(), "video2", "GelSight Mini R0B 28DJ-3ENE: Ge", 0, Some(("0c45", "636d")));
        fake_node(t.path(), "video3", "GelSight Mini R0B 28DJ-3ENE: Ge", 1, Some(("0c45", "636d")));
        let devices = video_devices_in(&t.path().join("class"));
        (t, devices)
    }

    #[test]
    fn reads_names_ids_and_indexes() {
        let (_t, d) = sysfs();
        assert_eq!(d.len(), 4);
        assert_eq!(d[2].path, PathBuf::from("/dev/video2"));
        assert_eq!(d[2].usb_id, Some(GELSIGHT_MINI_USB_ID));
        assert_eq!((d[0].index, d[1].index), (0, 1));
    }

    #[test]
    fn finds_the_capture_node_of_the_gelsight_not_the_metadata_node() {
        let (_t, d) = sysfs();
        for sel in ["auto", "0c45:636d", "28dj-3ene", "/dev/video2"] {
            let found = find_sensor(&d, &Selector::parse(sel)).unwrap();
            assert_eq!(found.path, PathBuf::from("/dev/video2"), "{sel}");
        }
        assert_eq!(find_sensor(&d, &Selector::parse("webcam")).unwrap().path, PathBuf::from("/dev/video0"));
    }

    #[test]
    fn missing_sensor_lists_what_is_there() {
        let (_t, d) = sysfs();
        let e = find_sensor(&d[..2], &Selector::Auto).unwrap_err();
        assert!(e.contains("GelSight Mini") && e.contains("/dev/video0 \"Integrated Webcam\" [0bda:5520]"), "{e}");
        let e = find_sensor(&[], &Selector::parse("/dev/video9")).unwrap_err();
        assert!(e.contains("/dev/video9") && e.contains("no video devices"), "{e}");
    }

    #[test]
    fn selectors_parse() {
        assert_eq!(Selector::parse(""), Selector::Auto);
        assert_eq!(Selector::parse("0C45:636D"), Selector::UsbId(0x0c45, 0x636d));
        assert_eq!(Selector::parse("GelSight: Mini"), Selector::Name("GelSight: Mini".into()));
        assert_eq!(Selector::parse("/dev/v4l/by-id/x"), Selector::Path("/dev/v4l/by-id/x".into()));
    }
}
