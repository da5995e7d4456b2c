//! The firmware's per-frame report line, parsed ([`FrameReport::parse`]) and printed
//! ([`FrameReport::line`]).
//!
//! `frame=<k> mask=<bits> out=<i>:<digest>,... det=<d> map=<d> lane=<d> occ=<d>` where `out`
//! lists the outputs of the heads that ran (index, FNV-1a 64 of the bytes, 16 hex digits) and
//! each decoded head is the latest result kept: `<frame it came from>:<count>:<digest>`, or
//! `-` before the head first ran. Counts: boxes, map cells (summed over classes), lanes,
//! occupied voxels. The firmware prints the `Display` of the core's
//! [`quadbev_core::decode::frame::FrameReport`]; [`FrameReport::line`] prints the same text
//! (tested), and `From` converts the core's report.

use quadbev_core::decode::frame;
pub use quadbev_core::decode::frame::Latest;

/// One frame's report.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameReport {
    /// Frame index.
    pub frame: u64,
    /// Head-mask bits.
    pub mask: u8,
    /// (output index, digest) of every output whose head ran, in output order.
    pub outputs: Vec<(usize, u64)>,
    /// Latest detection (box count).
    pub det: Option<Latest>,
    /// Latest map (cells over all classes).
    pub map: Option<Latest>,
    /// Latest lanes (lane count).
    pub lane: Option<Latest>,
    /// Latest occupancy (occupied voxels).
    pub occ: Option<Latest>,
}

impl From<&frame::FrameReport> for FrameReport {
    fn from(r: &frame::FrameReport) -> Self {
        Self {
            frame: r.frame,
            mask: r.mask.bits(),
            outputs: r.outputs().map(|o| (o.output, o.digest)).collect(),
            det: r.det,
            map: r.map,
            lane: r.lane,
            occ: r.occ,
        }
    }
}

fn latest_text(l: &Option<Latest>) -> String {
    match l {
        Some(l) => format!("{}:{}:{:016x}", l.frame, l.count, l.digest),
        None => "-".into(),
    }
}

fn parse_latest(s: &str) -> Option<Option<Latest>> {
    if s == "-" {
        return Some(None);
    }
    let mut it = s.split(':');
    let frame = it.next()?.parse().ok()?;
    let count = it.next()?.parse().ok()?;
    let digest = u64::from_str_radix(it.next()?, 16).ok()?;
    if it.next().is_some() {
        return None;
    }
    Some(Some(Latest {
        frame,
        count,
        digest,
    }))
}

impl FrameReport {
    /// The report line (module doc).
    pub fn line(&self) -> String {
        let outs: Vec<String> = (self.outputs.iter())
            .map(|(i, d)| format!("{i}:{d:016x}"))
            .collect();
        format!(
            "frame={} mask={} out={} det={} map={} lane={} occ={}",
            self.frame,
            self.mask,
            outs.join(","),
            latest_text(&self.det),
            latest_text(&self.map),
            latest_text(&self.lane),
            latest_text(&self.occ)
        )
    }

    /// Parses a report line; `None` if `line` is not one.
    pub fn parse(line: &str) -> Option<Self> {
        let mut fields = line.trim().split(' ');
        let mut field = |key: &str| -> Option<&str> { fields.next()?.strip_prefix(key) };
        let frame = field("frame=")?.parse().ok()?;
        let mask = field("mask=")?.parse().ok()?;
        let outs = field("out=")?;
        let mut outputs = Vec::new();
        for o in outs.split(',').filter(|o| !o.is_empty()) {
            let (i, d) = o.split_once(':')?;
            outputs.push((i.parse().ok()?, u64::from_str_radix(d, 16).ok()?));
        }
        let det = parse_latest(field("det=")?)?;
        let map = parse_latest(field("map=")?)?;
        let lane = parse_latest(field("lane=")?)?;
        let occ = parse_latest(field("occ=")?)?;
        if fields.next().is_some() {
            return None;
        }
        Some(Self {
            frame,
            mask,
            outputs,
            det,
            map,
            lane,
            occ,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use quadbev_core::decode::frame::DecodeStats;
    use quadbev_core::exec::HeadMask;

    #[test]
    fn report_lines_round_trip() {
        let r = FrameReport {
            frame: 3,
            mask: 9,
            outputs: vec![(0, 0x0123_4567_89ab_cdef), (11, 7)],
            det: Some(Latest {
                frame: 3,
                count: 12,
                digest: u64::MAX,
            }),
            map: None,
            lane: Some(Latest {
                frame: 1,
                count: 0,
                digest: 5,
            }),
            occ: None,
        };
        let line = r.line();
        assert_eq!(
            line,
            "frame=3 mask=9 out=0:0123456789abcdef,11:0000000000000007 \
             det=3:12:ffffffffffffffff map=- lane=1:0:0000000000000005 occ=-"
        );
        assert_eq!(FrameReport::parse(&line), Some(r));
        assert_eq!(FrameReport::parse("stack_peak=100"), None);
        assert_eq!(FrameReport::parse(&format!("{line} extra")), None);
    }

    /// The core report's `Display` (what the firmware prints) is the host's line, and it
    /// parses back to the converted report.
    #[test]
    fn core_report_prints_the_host_line() {
        let mut digests = [0u64; 64];
        digests[2] = 0xab;
        digests[5] = u64::MAX;
        let core = frame::FrameReport {
            frame: 7,
            mask: HeadMask::DET.union(HeadMask::OCC),
            ran: 1 << 2 | 1 << 5,
            digests,
            det: Some(Latest {
                frame: 7,
                count: 3,
                digest: 1,
            }),
            map: None,
            lane: None,
            occ: Some(Latest {
                frame: 4,
                count: 99,
                digest: 0x1234,
            }),
            stats: DecodeStats::default(),
        };
        let host = FrameReport::from(&core);
        assert_eq!(core.to_string(), host.line());
        assert_eq!(FrameReport::parse(&core.to_string()), Some(host));
        let mut none = core.clone();
        none.ran = 0;
        none.det = None;
        none.occ = None;
        assert_eq!(
            none.to_string(),
            "frame=7 mask=9 out= det=- map=- lane=- occ=-"
        );
    }
}
