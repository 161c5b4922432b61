//! The black box: the last seconds of cycles in a fixed ring (no allocation per cycle), written
//! to a CSV file when a fault fires, so that what led to it can be read afterwards.

use std::io::Write;
use std::path::Path;

use crate::joints::{JointVec, MAX_JOINTS};

/// One cycle as the black box keeps it (model order).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleRecord {
    pub t_s: f64,
    pub period_s: f64,
    pub link_ok: bool,
    pub fresh: bool,
    pub controlled: bool,
    /// The fault the arm was held for (0: none; see [`super::Fault`]'s order: 1 link lost,
    /// 2 stale, 3 device flags).
    pub fault: u8,
    pub q: JointVec,
    pub torque_nm: JointVec,
}

impl Default for CycleRecord {
    fn default() -> Self {
        Self {
            t_s: 0.0,
            period_s: 0.0,
            link_ok: false,
            fresh: false,
            controlled: false,
            fault: 0,
            q: JointVec::zeros(0),
            torque_nm: JointVec::zeros(0),
        }
    }
}

/// A ring of the last `N` cycles.
pub struct BlackBox<const N: usize> {
    ring: Box<[CycleRecord; N]>,
    next: usize,
    len: usize,
}

impl<const N: usize> Default for BlackBox<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> BlackBox<N> {
    /// An empty ring (its storage is allocated here, once).
    pub fn new() -> Self {
        Self {
            ring: Box::new([CycleRecord::default(); N]),
            next: 0,
            len: 0,
        }
    }

    /// Keep one cycle (the oldest goes when full).
    pub fn push(&mut self, r: CycleRecord) {
        if N == 0 {
            return;
        }
        self.ring[self.next] = r;
        self.next = (self.next + 1) % N;
        self.len = (self.len + 1).min(N);
    }

    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The kept cycles, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &CycleRecord> {
        let start = (self.next + N - self.len) % N.max(1);
        (0..self.len).map(move |k| &self.ring[(start + k) % N])
    }

    /// The kept cycles, oldest first, into a new vector (for the writer: a fault is rare).
    pub fn to_vec(&self) -> Vec<CycleRecord> {
        self.iter().copied().collect()
    }
}

/// Write `records` as CSV: `t_s,period_s,link_ok,fresh,controlled,fault,q0..,tau0..`.
pub fn write_csv(path: &Path, records: &[CycleRecord]) -> std::io::Result<()> {
    let n = records
        .iter()
        .map(|r| r.q.len())
        .max()
        .unwrap_or(0)
        .min(MAX_JOINTS);
    let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
    write!(out, "t_s,period_s,link_ok,fresh,controlled,fault")?;
    for k in 0..n {
        write!(out, ",q{k}_rad")?;
    }
    for k in 0..n {
        write!(out, ",tau{k}_nm")?;
    }
    writeln!(out)?;
    for r in records {
        write!(
            out,
            "{},{},{},{},{},{}",
            r.t_s, r.period_s, r.link_ok as u8, r.fresh as u8, r.controlled as u8, r.fault
        )?;
        for k in 0..n {
            write!(out, ",{}", r.q.get(k).copied().unwrap_or(f64::NAN))?;
        }
        for k in 0..n {
            write!(out, ",{}", r.torque_nm.get(k).copied().unwrap_or(f64::NAN))?;
        }
        writeln!(out)?;
    }
    out.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(t: f64) -> CycleRecord {
        CycleRecord {
            t_s: t,
            q: JointVec::from_slice(&[t, -t]).unwrap(),
            torque_nm: JointVec::from_slice(&[1.0, 2.0]).unwrap(),
            ..CycleRecord::default()
        }
    }

    #[test]
    fn the_ring_keeps_the_last_cycles_in_order() {
        let mut b = BlackBox::<4>::new();
        assert!(b.is_empty());
        for k in 0..3 {
            b.push(rec(k as f64));
        }
        let t: Vec<f64> = b.iter().map(|r| r.t_s).collect();
        assert_eq!(t, [0.0, 1.0, 2.0]);
        for k in 3..10 {
            b.push(rec(k as f64));
        }
        let t: Vec<f64> = b.iter().map(|r| r.t_s).collect();
        assert_eq!(t, [6.0, 7.0, 8.0, 9.0]);
        assert_eq!(b.len(), 4);
    }

    #[test]
    fn the_csv_has_a_header_and_a_row_per_cycle() {
        let dir = std::env::temp_dir().join(format!("mavarm-bb-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("bb.csv");
        let mut b = BlackBox::<8>::new();
        b.push(rec(0.5));
        b.push(CycleRecord {
            fault: 2,
            ..rec(0.75)
        });
        write_csv(&p, &b.to_vec()).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[0],
            "t_s,period_s,link_ok,fresh,controlled,fault,q0_rad,q1_rad,tau0_nm,tau1_nm"
        );
        assert_eq!(lines[1], "0.5,0,0,0,0,0,0.5,-0.5,1,2");
        assert_eq!(lines[2], "0.75,0,0,0,0,2,0.75,-0.75,1,2");
        assert_eq!(lines.len(), 3);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
