//! salsa's VLP-16 decoding against a decoder nobody here wrote: tier4/nebula's cloud of the
//! last of four real dual-return scans (`../shared/data/real/`, see its README), return by
//! return.
//!
//! nebula differs from the sensor manual's rule (SPEC.md, "VLP-16 packets") in two known ways,
//! which this test models explicitly instead of widening its tolerance:
//!
//! 1. The second block of a dual-return pair (the strongest return, kept where it differs
//!    from the last) gets the azimuth of the *next* pair's block, uninterpolated: nebula's
//!    loop carries `azimuth = azimuth_next` from block to block, and in dual mode
//!    `azimuth_next` has already moved on to block + 2.
//! 2. The last pair of a packet is not interpolated at all: its gap is 0 (the README's
//!    "it does not interpolate the azimuth of the last block pair of a packet").
//!
//! nebula also rounds every azimuth to 0.01 degree (its sin/cos tables are indexed in
//! hundredths), up to 1.3 mm at the 15 m of this scan: inside the tolerance.
//! Everything else must agree within 5 mm, and every return must pair up one to one: nebula
//! writes an identical pair of returns once, as salsa does.

// Helpers of a test crate unwrap like its tests (clippy.toml allows it in #[test] only).
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;

use salsa::bag::Bag;
use salsa::msgs::{self, Vlp16Return, VLP16_ELEVATION_DEG};

const TOLERANCE_M: f64 = 0.005;
/// nebula's azimuths are whole hundredths of a degree; ours are not rounded.
const NEBULA_ROUNDING_DEG: f64 = 0.005 + 1e-4;

fn real(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/real").join(name)
}

struct PcdPoint {
    xyz: [f64; 3],
    ring: u16,
    azimuth_deg: f64,
    distance: f64,
}

/// A binary PCD as nebula writes it, read through its own header (FIELDS, SIZE, TYPE).
fn read_pcd(path: &PathBuf) -> Vec<PcdPoint> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let marker = b"DATA binary\n";
    let body_at = bytes.windows(marker.len()).position(|w| w == marker).expect("a binary PCD") + marker.len();
    let header = std::str::from_utf8(&bytes[..body_at]).unwrap();
    let line = |key: &str| -> Vec<&str> {
        header.lines().find(|l| l.starts_with(key)).unwrap_or_else(|| panic!("PCD header has no {key}")).split_whitespace().skip(1).collect()
    };
    let names = line("FIELDS");
    let sizes: Vec<usize> = line("SIZE").iter().map(|s| s.parse().unwrap()).collect();
    let types = line("TYPE");
    let count: usize = line("POINTS")[0].parse().unwrap();
    let mut offsets = Vec::new();
    let mut step = 0;
    for s in &sizes {
        offsets.push(step);
        step += s;
    }
    let field = |name: &str| names.iter().position(|n| *n == name).unwrap_or_else(|| panic!("PCD has no field {name}"));
    let body = &bytes[body_at..];
    assert_eq!(body.len(), count * step, "PCD body size");
    let f32_at = |p: &[u8], i: usize| {
        assert_eq!((types[i], sizes[i]), ("F", 4));
        f32::from_le_bytes(p[offsets[i]..offsets[i] + 4].try_into().unwrap()) as f64
    };
    let (x, y, z, ch, az, dist) = (field("x"), field("y"), field("z"), field("channel"), field("azimuth"), field("distance"));
    assert_eq!((types[ch], sizes[ch]), ("U", 2));
    body.chunks_exact(step)
        .map(|p| PcdPoint {
            xyz: [f32_at(p, x), f32_at(p, y), f32_at(p, z)],
            ring: u16::from_le_bytes(p[offsets[ch]..offsets[ch] + 2].try_into().unwrap()),
            azimuth_deg: f32_at(p, az).to_degrees(),
            distance: f32_at(p, dist),
        })
        .collect()
}

/// nebula's `channel` is the ring: lasers ordered by elevation.
fn ring(laser: u8) -> u16 {
    VLP16_ELEVATION_DEG.iter().filter(|&&e| e < VLP16_ELEVATION_DEG[laser as usize]).count() as u16
}

fn angle_diff(a: f64, b: f64) -> f64 {
    (a - b + 180.0).rem_euclid(360.0) - 180.0
}

/// The azimuth nebula computes for one of our returns, with its two quirks.
fn nebula_azimuth(r: &Vlp16Return, packet_azimuths: &[u16; 12]) -> (f64, &'static str) {
    match r.block {
        10 | 11 => (r.block_azimuth as f64 / 100.0, "last pair, not interpolated"),
        b if b % 2 == 1 => (packet_azimuths[b as usize + 1] as f64 / 100.0, "second of a pair, next pair's azimuth"),
        _ => (r.azimuth_deg, "manual's rule"),
    }
}

#[test]
fn dual_return_packets_decode_as_nebula_does_where_nebula_follows_the_manual() {
    let bag = Bag::open(&real("nebula_vlp16_velodynescan.bag")).unwrap();
    let cloud = read_pcd(&real("nebula_vlp16_scan3.pcd"));
    assert_eq!(cloud.len(), 14_831, "the README's point count");

    // Every return of the four scans, in packet order, with each packet's block azimuths.
    let mut ours: Vec<(Vlp16Return, [u16; 12])> = Vec::new();
    let mut modes = std::collections::BTreeSet::new();
    let entries = bag.index.clone();
    bag.read_messages(&entries, |conn, _, data| {
        assert_eq!(conn.msg_type, msgs::VELODYNE_SCAN);
        let mut returns = Vec::new();
        msgs::decode_velodyne_returns(data, |r| returns.push(r)).unwrap();
        let packets = velodyne_packets(data);
        for p in &packets {
            modes.insert(p[1204]);
        }
        let base = ours.len();
        ours.extend(returns.into_iter().map(|r| {
            let p = &packets[r.packet as usize];
            let az: [u16; 12] = std::array::from_fn(|b| u16::from_le_bytes([p[b * 100 + 2], p[b * 100 + 3]]));
            (r, az)
        }));
        assert!(ours.len() > base);
        Ok(())
    })
    .unwrap();
    assert_eq!(modes.into_iter().collect::<Vec<_>>(), vec![0x39], "the recording is in dual-return mode");

    // nebula's scan starts where the azimuth passes 0 in the third message and runs in packet
    // order: pair its points with ours by ring and range, allowing no gaps.
    let matches = |o: &Vlp16Return, q: &PcdPoint| ring(o.laser) == q.ring && (o.range_m - q.distance).abs() < 1e-4;
    let start = (0..ours.len())
        .find(|&s| {
            matches(&ours[s].0, &cloud[0])
                && angle_diff(ours[s].0.azimuth_deg, cloud[0].azimuth_deg).abs() < 0.5
                && cloud.iter().zip(&ours[s..]).all(|(q, (o, _))| matches(o, q))
        })
        .expect("nebula's points are a run of salsa's returns, one to one");

    let mut by_rule: std::collections::BTreeMap<&str, (usize, f64)> = Default::default();
    for (q, (o, az)) in cloud.iter().zip(&ours[start..]) {
        let where_ = format!("packet {} block {} laser {} range {:.3}", o.packet, o.block, o.laser, o.range_m);
        let (expected_az, rule) = nebula_azimuth(o, az);
        let az_err = angle_diff(q.azimuth_deg, expected_az).abs();
        assert!(az_err <= NEBULA_ROUNDING_DEG, "{where_} ({rule}): nebula's azimuth {:.4} vs {:.4}", q.azimuth_deg, expected_az);
        // Put nebula's point at our azimuth: what is left is range and elevation.
        let turn = angle_diff(q.azimuth_deg, o.azimuth_deg).to_radians();
        let (s, c) = turn.sin_cos();
        let moved = [c * q.xyz[0] - s * q.xyz[1], s * q.xyz[0] + c * q.xyz[1], q.xyz[2]];
        let compare = if rule == "manual's rule" { q.xyz } else { moved };
        let err = (0..3).map(|i| (o.point[i] as f64 - compare[i]).powi(2)).sum::<f64>().sqrt();
        assert!(err < TOLERANCE_M, "{where_} ({rule}): {err:.4} m from nebula's point");
        let e = by_rule.entry(rule).or_default();
        e.0 += 1;
        e.1 = e.1.max(err);
    }
    for (rule, (n, max)) in &by_rule {
        println!("{rule}: {n} returns, max {:.2} mm", max * 1000.0);
    }
    assert!(by_rule["manual's rule"].0 > 12_000, "{by_rule:?}");
    assert!(by_rule["second of a pair, next pair's azimuth"].0 > 100, "{by_rule:?}");
}

/// The packets of a VelodyneScan, as raw 1206-byte slices (the test's own small parser).
fn velodyne_packets(data: &[u8]) -> Vec<&[u8]> {
    let u32_at = |at: usize| u32::from_le_bytes(data[at..at + 4].try_into().unwrap()) as usize;
    let frame_len = u32_at(12);
    let mut at = 16 + frame_len;
    let n = u32_at(at);
    at += 4;
    (0..n)
        .map(|i| {
            let p = at + i * (8 + 1206) + 8;
            &data[p..p + 1206]
        })
        .collect()
}

#[test]
fn single_mode_interpolates_both_sequences_through_the_block_gap() {
    // One strongest-mode packet, blocks 0.40 degree apart, every return at 10 m.
    let mut packet = [0u8; 1206];
    for b in 0..12 {
        let blk = &mut packet[b * 100..(b + 1) * 100];
        blk[0] = 0xff;
        blk[1] = 0xee;
        blk[2..4].copy_from_slice(&(1000u16 + 40 * b as u16).to_le_bytes());
        for ch in 0..32 {
            blk[4 + ch * 3..6 + ch * 3].copy_from_slice(&5000u16.to_le_bytes());
        }
    }
    packet[1204] = 0x37;
    packet[1205] = 0x22;
    let returns = decode(&packet);
    assert_eq!(returns.len(), 12 * 32);
    for r in &returns {
        let expected = 10.0 + 0.4 * r.block as f64 + 0.4 * (r.laser as f64 * 2.304 + r.sequence as f64 * 55.296) / 110.592;
        assert!((r.azimuth_deg - expected).abs() < 1e-9, "{r:?}");
    }
    // Laser 15 of the second sequence: 0.4 * 89.856 / 110.592 = 0.325 degree on.
    let last = returns.iter().find(|r| r.block == 0 && r.sequence == 1 && r.laser == 15).unwrap();
    assert!((last.azimuth_deg - 10.325).abs() < 1e-9);

    // Dual mode: pairs share an azimuth; the gap runs to the next pair; the last pair reuses
    // the one before; a strongest return equal to the last one is dropped, others kept.
    for b in 0..12 {
        packet[b * 100 + 2..b * 100 + 4].copy_from_slice(&(1000u16 + 40 * (b / 2) as u16).to_le_bytes());
    }
    packet[3 * 100 + 4..3 * 100 + 6].copy_from_slice(&6000u16.to_le_bytes()); // block 3, laser 0: a farther echo
    packet[1204] = 0x39;
    let returns = decode(&packet);
    assert_eq!(returns.len(), 6 * 32 + 1);
    for r in &returns {
        let expected = 10.0 + 0.4 * (r.block / 2) as f64 + 0.4 * (r.laser as f64 * 2.304 + r.sequence as f64 * 55.296) / 110.592;
        assert!((r.azimuth_deg - expected).abs() < 1e-9, "{r:?}");
    }
    let echo = returns.iter().find(|r| r.block == 3).unwrap();
    assert_eq!((echo.laser, echo.sequence, echo.range_m), (0, 0, 12.0));

    for (byte, value, says) in [(1204, 0x3a, "return mode 0x3a"), (1205, 0x24, "product id 0x24")] {
        let mut bad = packet;
        bad[byte] = value;
        let err = msgs::decode_velodyne_returns(&scan_message(&[&bad, &packet]), |_| {}).unwrap_err().to_string();
        assert!(err.contains("packet 0") && err.contains(says), "{err}");
        let err = msgs::decode_velodyne_returns(&scan_message(&[&packet, &bad]), |_| {}).unwrap_err().to_string();
        assert!(err.contains("packet 1") && err.contains(says), "{err}");
    }
}

fn scan_message(packets: &[&[u8; 1206]]) -> Vec<u8> {
    let mut m = Vec::new();
    m.extend_from_slice(&0u32.to_le_bytes()); // seq
    m.extend_from_slice(&[0u8; 8]); // stamp
    m.extend_from_slice(&8u32.to_le_bytes());
    m.extend_from_slice(b"velodyne");
    m.extend_from_slice(&(packets.len() as u32).to_le_bytes());
    for p in packets {
        m.extend_from_slice(&[0u8; 8]);
        m.extend_from_slice(*p);
    }
    m
}

fn decode(packet: &[u8; 1206]) -> Vec<Vlp16Return> {
    let mut out = Vec::new();
    let frame = msgs::decode_velodyne_returns(&scan_message(&[packet]), |r| out.push(r)).unwrap();
    assert_eq!(frame, "velodyne");
    out
}
