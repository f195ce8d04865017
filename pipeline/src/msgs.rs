//! Decoders for the source messages a SCAND bag carries. Each reads the ROS1 serialization
//! with bounds checks (a malformed message is an error, never a panic or a huge allocation).

use dataset_schema::{Ros1Reader, SchemaResult};

use crate::geometry::{Quat, Rigid3};

pub const ODOMETRY: &str = "nav_msgs/Odometry";
pub const TF_MESSAGE: &str = "tf2_msgs/TFMessage";
/// tf's message before tf2: the same fields (and md5), under another name.
pub const TF1_MESSAGE: &str = "tf/tfMessage";
pub const POINT_CLOUD2: &str = "sensor_msgs/PointCloud2";
pub const COMPRESSED_IMAGE: &str = "sensor_msgs/CompressedImage";
pub const VELODYNE_SCAN: &str = "velodyne_msgs/VelodyneScan";
pub const CAMERA_INFO: &str = "sensor_msgs/CameraInfo";

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Header<'a> {
    pub stamp_ns: i64,
    pub frame_id: &'a str,
}

fn header<'a>(r: &mut Ros1Reader<'a>) -> SchemaResult<Header<'a>> {
    r.u32("header.seq")?;
    let stamp_ns = r.time("header.stamp")?;
    let frame_id = r.string("header.frame_id")?;
    Ok(Header { stamp_ns, frame_id })
}

fn quat(r: &mut Ros1Reader) -> SchemaResult<Quat> {
    Ok(Quat { x: r.f64("orientation.x")?, y: r.f64("orientation.y")?, z: r.f64("orientation.z")?, w: r.f64("orientation.w")? })
}

fn vec3(r: &mut Ros1Reader, field: &'static str) -> SchemaResult<[f64; 3]> {
    Ok([r.f64(field)?, r.f64(field)?, r.f64(field)?])
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Odometry {
    pub header_stamp_ns: i64,
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

pub fn decode_odometry(data: &[u8]) -> SchemaResult<Odometry> {
    let mut r = Ros1Reader::new(data, ODOMETRY);
    let h = header(&mut r)?;
    r.string("child_frame_id")?;
    let p = vec3(&mut r, "pose.pose.position")?;
    let q = quat(&mut r)?;
    r.skip(36 * 8, "pose.covariance")?;
    r.skip(6 * 8 + 36 * 8, "twist")?;
    r.finish()?;
    Ok(Odometry { header_stamp_ns: h.stamp_ns, x: p[0], y: p[1], yaw: q.yaw() })
}

#[derive(Debug, Clone, PartialEq)]
pub struct Transform {
    pub parent: String,
    pub child: String,
    pub transform: Rigid3,
}

/// Frame ids with and without the leading slash of tf1 name the same frame.
pub fn frame_name(id: &str) -> &str {
    id.trim_start_matches('/')
}

pub fn decode_tf(data: &[u8]) -> SchemaResult<Vec<Transform>> {
    let mut r = Ros1Reader::new(data, TF_MESSAGE);
    // A TransformStamped is at least 16 (header) + 4 (child) + 56 (transform) bytes.
    let n = r.array_len("transforms", 76)?;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let h = header(&mut r)?;
        let child = r.string("child_frame_id")?;
        let t = vec3(&mut r, "transform.translation")?;
        let q = quat(&mut r)?;
        out.push(Transform {
            parent: frame_name(h.frame_id).to_owned(),
            child: frame_name(child).to_owned(),
            transform: Rigid3 { rotation: q.normalized(), translation: t },
        });
    }
    r.finish()?;
    Ok(out)
}

pub struct Image<'a> {
    pub format: &'a str,
    pub data: &'a [u8],
}

pub fn decode_compressed_image(data: &[u8]) -> SchemaResult<Image<'_>> {
    let m = dataset_schema::CompressedImage::decode(data)?;
    Ok(Image { format: m.format, data: m.data })
}

pub use dataset_schema::metadata::CameraInfo;

/// The camera's size, K and distortion from a `sensor_msgs/CameraInfo` (published on `topic`).
pub fn decode_camera_info(data: &[u8], topic: &str) -> SchemaResult<CameraInfo> {
    let mut r = Ros1Reader::new(data, CAMERA_INFO);
    header(&mut r)?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    let distortion_model = r.string("distortion_model")?.to_owned();
    let n = r.array_len("D", 8)?;
    let d = (0..n).map(|_| r.f64("D")).collect::<SchemaResult<Vec<f64>>>()?;
    let mut k = [0.0; 9];
    for v in k.iter_mut() {
        *v = r.f64("K")?;
    }
    r.skip(9 * 8 + 12 * 8, "R, P")?;
    r.skip(2 * 4 + 4 * 4 + 1, "binning, roi")?;
    r.finish()?;
    if !(k[0].is_finite() && k[0] > 0.0 && k[4].is_finite() && k[4] > 0.0 && k[2].is_finite() && k[5].is_finite()) || width == 0 || height == 0 {
        return Err(dataset_schema::SchemaError::BadValue {
            context: CAMERA_INFO,
            field: "K",
            value: format!("{k:?} for {width}x{height}"),
            expected: "positive focal lengths and a non-empty image (an uncalibrated camera has K all zero)",
        });
    }
    Ok(CameraInfo { topic: topic.to_owned(), width, height, fx: k[0], fy: k[4], cx: k[2], cy: k[5], distortion_model, d })
}

/// A decoded point cloud: points in the sensor frame, in f32 as they are recorded.
#[derive(Debug, Default, Clone)]
pub struct Cloud {
    pub frame_id: String,
    pub points: Vec<[f32; 3]>,
}

const PF_INT8: u8 = 1;
const PF_UINT8: u8 = 2;
const PF_INT16: u8 = 3;
const PF_UINT16: u8 = 4;
const PF_INT32: u8 = 5;
const PF_UINT32: u8 = 6;
const PF_FLOAT32: u8 = 7;
const PF_FLOAT64: u8 = 8;

fn datatype_size(t: u8) -> Option<usize> {
    Some(match t {
        PF_INT8 | PF_UINT8 => 1,
        PF_INT16 | PF_UINT16 => 2,
        PF_INT32 | PF_UINT32 | PF_FLOAT32 => 4,
        PF_FLOAT64 => 8,
        _ => return None,
    })
}

fn bad(field: &'static str, value: String, expected: &'static str) -> dataset_schema::SchemaError {
    dataset_schema::SchemaError::BadValue { context: POINT_CLOUD2, field, value, expected }
}

/// Decodes x, y, z of every point, whatever the field layout: the offsets and types come
/// from the message's own field list.
pub fn decode_pointcloud2(data: &[u8]) -> SchemaResult<Cloud> {
    let mut r = Ros1Reader::new(data, POINT_CLOUD2);
    let h = header(&mut r)?;
    let height = r.u32("height")? as usize;
    let width = r.u32("width")? as usize;
    let nfields = r.array_len("fields", 13)?;
    let mut xyz: [Option<(usize, u8)>; 3] = [None; 3];
    for _ in 0..nfields {
        let name = r.string("fields.name")?;
        let offset = r.u32("fields.offset")? as usize;
        let datatype = r.u8("fields.datatype")?;
        let _count = r.u32("fields.count")?;
        let slot = match name {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ => continue,
        };
        xyz[slot] = Some((offset, datatype));
    }
    let big_endian = r.u8("is_bigendian")? != 0;
    let point_step = r.u32("point_step")? as usize;
    let row_step = r.u32("row_step")? as usize;
    let payload = r.bytes("data")?;
    r.u8("is_dense")?;
    r.finish()?;

    let mut fields = [(0usize, 0u8); 3];
    for (i, f) in xyz.iter().enumerate() {
        let (offset, t) = f.ok_or_else(|| bad("fields", format!("no `{}` field", ["x", "y", "z"][i]), "fields x, y and z"))?;
        let size = datatype_size(t).ok_or_else(|| bad("fields.datatype", t.to_string(), "a PointField datatype 1..8"))?;
        if offset + size > point_step {
            return Err(bad("fields.offset", format!("{offset}+{size} > point_step {point_step}"), "fields inside point_step"));
        }
        fields[i] = (offset, t);
    }
    if point_step == 0 {
        return Err(bad("point_step", "0".into(), "a positive point size"));
    }
    if row_step < width.saturating_mul(point_step) {
        return Err(bad("row_step", row_step.to_string(), "at least width * point_step"));
    }
    let needed = height.saturating_mul(row_step);
    if payload.len() < needed {
        return Err(bad("data", format!("{} bytes", payload.len()), "height * row_step bytes"));
    }
    let read = |p: &[u8], (o, t): (usize, u8)| -> f32 {
        macro_rules! num {
            ($ty:ty, $n:expr) => {{
                let b: [u8; $n] = p[o..o + $n].try_into().expect("checked");
                if big_endian {
                    <$ty>::from_be_bytes(b)
                } else {
                    <$ty>::from_le_bytes(b)
                }
            }};
        }
        match t {
            PF_FLOAT32 => num!(f32, 4),
            PF_FLOAT64 => num!(f64, 8) as f32,
            PF_INT8 => p[o] as i8 as f32,
            PF_UINT8 => p[o] as f32,
            PF_INT16 => num!(i16, 2) as f32,
            PF_UINT16 => num!(u16, 2) as f32,
            PF_INT32 => num!(i32, 4) as f32,
            _ => num!(u32, 4) as f32,
        }
    };
    let mut points = Vec::with_capacity(height * width);
    if !big_endian && fields.iter().all(|&(_, t)| t == PF_FLOAT32) {
        // Every SCAND cloud and every driver we know of: the general reader's per-field
        // dispatch is most of a cloud's decoding time.
        let [ox, oy, oz] = fields.map(|(o, _)| o);
        let f32_at = |b: &[u8], o: usize| f32::from_le_bytes(b[o..o + 4].try_into().expect("4 bytes"));
        let packed = oy == ox + 4 && oz == ox + 8;
        for row in 0..height {
            let row_bytes = &payload[row * row_step..row * row_step + width * point_step];
            if packed {
                // x, y and z side by side (every driver's layout): one bounds check a point.
                points.extend(row_bytes.chunks_exact(point_step).map(|p| {
                    let b: &[u8; 12] = p[ox..ox + 12].try_into().expect("12 bytes");
                    [f32_at(b, 0), f32_at(b, 4), f32_at(b, 8)]
                }));
            } else {
                points.extend(row_bytes.chunks_exact(point_step).map(|p| [f32_at(p, ox), f32_at(p, oy), f32_at(p, oz)]));
            }
        }
        return Ok(Cloud { frame_id: frame_name(h.frame_id).to_owned(), points });
    }
    for row in 0..height {
        let row_bytes = &payload[row * row_step..row * row_step + width * point_step];
        for p in row_bytes.chunks_exact(point_step) {
            points.push([read(p, fields[0]), read(p, fields[1]), read(p, fields[2])]);
        }
    }
    Ok(Cloud { frame_id: frame_name(h.frame_id).to_owned(), points })
}

/// VLP-16 packet layout and timing (Velodyne VLP-16 user manual, "Data Packet Format" and
/// "Precision Azimuth Calculation").
pub const VLP16_PACKET_BYTES: usize = 1206;
const VLP16_BLOCKS: usize = 12;
const VLP16_BLOCK_BYTES: usize = 100;
const VLP16_BLOCK_FLAG: [u8; 2] = [0xff, 0xee];
/// Vertical angle of laser ids 0..15, degrees.
pub const VLP16_ELEVATION_DEG: [f64; 16] = [-15., 1., -13., 3., -11., 5., -9., 7., -7., 9., -5., 11., -3., 13., -1., 15.];
/// Distance unit of the packets, metres.
pub const VLP16_DISTANCE_UNIT: f64 = 0.002;
/// Factory bytes: byte 1204 is the return mode, byte 1205 the product.
pub const VLP16_RETURN_MODE_BYTE: usize = 1204;
pub const VLP16_PRODUCT_BYTE: usize = 1205;
pub const VLP16_PRODUCT_ID: u8 = 0x22;
/// Time between two lasers of a firing sequence, between firing sequences, and the two
/// sequences of a block (microseconds).
pub const VLP16_LASER_US: f64 = 2.304;
pub const VLP16_SEQUENCE_US: f64 = 55.296;
pub const VLP16_BLOCK_US: f64 = 110.592;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReturnMode {
    Strongest,
    Last,
    Dual,
}

impl ReturnMode {
    pub fn from_byte(b: u8) -> Option<ReturnMode> {
        match b {
            0x37 => Some(ReturnMode::Strongest),
            0x38 => Some(ReturnMode::Last),
            0x39 => Some(ReturnMode::Dual),
            _ => None,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            ReturnMode::Strongest => "strongest",
            ReturnMode::Last => "last",
            ReturnMode::Dual => "dual",
        }
    }
}

/// One return of a VLP-16 packet, located in the packet, with its point in the sensor frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vlp16Return {
    /// Index of the packet in its scan message.
    pub packet: u32,
    pub block: u8,
    /// 0 or 1: which firing sequence of the block.
    pub sequence: u8,
    pub laser: u8,
    pub range_m: f64,
    /// The firing's azimuth (degrees, in [0, 360)), after the timing correction.
    pub azimuth_deg: f64,
    /// The block's azimuth as recorded (0.01 degree).
    pub block_azimuth: u16,
    pub point: [f32; 3],
}

fn packet_error(field: &'static str, value: String, expected: &'static str) -> dataset_schema::SchemaError {
    dataset_schema::SchemaError::BadValue { context: VELODYNE_SCAN, field, value, expected }
}

/// Fraction of a block's azimuth gap at which laser `laser` of sequence `sequence` fires.
fn firing_fraction(sequence: usize, laser: usize) -> f64 {
    (laser as f64 * VLP16_LASER_US + sequence as f64 * VLP16_SEQUENCE_US) / VLP16_BLOCK_US
}

/// Decodes one packet (SPEC.md, "VLP-16 packets"), calling `f` with each return.
fn decode_vlp16_packet(packet: &[u8], index: u32, trig: &Vlp16Trig, f: &mut impl FnMut(Vlp16Return)) -> SchemaResult<()> {
    let product = packet[VLP16_PRODUCT_BYTE];
    if product != VLP16_PRODUCT_ID {
        return Err(packet_error("packets.data", format!("packet {index}: product id 0x{product:02x} (byte 1205)"), "a VLP-16 packet (product id 0x22)"));
    }
    let mode_byte = packet[VLP16_RETURN_MODE_BYTE];
    let mode = ReturnMode::from_byte(mode_byte).ok_or_else(|| {
        packet_error(
            "packets.data",
            format!("packet {index}: return mode 0x{mode_byte:02x} (byte 1204)"),
            "return mode 0x37 (strongest), 0x38 (last) or 0x39 (dual)",
        )
    })?;
    let mut azimuth = [0u16; VLP16_BLOCKS];
    for (b, az) in azimuth.iter_mut().enumerate() {
        let blk = &packet[b * VLP16_BLOCK_BYTES..(b + 1) * VLP16_BLOCK_BYTES];
        if blk[..2] != VLP16_BLOCK_FLAG {
            return Err(packet_error("packets.data", format!("packet {index} block {b}: flag {:02x}{:02x}", blk[0], blk[1]), "block flag ffee"));
        }
        *az = u16::from_le_bytes([blk[2], blk[3]]);
        if *az >= 36000 {
            return Err(packet_error("packets.data", format!("packet {index} block {b}: azimuth {az}"), "an azimuth below 36000 (0.01 degree)"));
        }
    }
    // In dual mode blocks 2k and 2k+1 are the last and the strongest return of the same
    // firings: they share an azimuth, and the gap runs to the next pair.
    let step = if mode == ReturnMode::Dual { 2 } else { 1 };
    let gap = |b: usize| -> f64 {
        let first = b - b % step;
        let (from, to) = if first + step < VLP16_BLOCKS { (first, first + step) } else { (first - step, first) };
        ((azimuth[to] as i32 - azimuth[from] as i32).rem_euclid(36000)) as f64 / 100.0
    };
    for (b, &block_azimuth) in azimuth.iter().enumerate() {
        let blk = &packet[b * VLP16_BLOCK_BYTES..(b + 1) * VLP16_BLOCK_BYTES];
        let partner = (mode == ReturnMode::Dual && b % 2 == 1).then(|| &packet[(b - 1) * VLP16_BLOCK_BYTES..b * VLP16_BLOCK_BYTES]);
        let az0 = block_azimuth as f64 / 100.0;
        let g = gap(b);
        for ch in 0..32 {
            let o = 4 + ch * 3;
            let raw = u16::from_le_bytes([blk[o], blk[o + 1]]);
            if raw == 0 {
                continue; // no return
            }
            if partner.is_some_and(|p| p[o..o + 2] == blk[o..o + 2]) {
                continue; // the strongest return is the last one: the same point twice
            }
            let (sequence, laser) = (ch / 16, ch % 16);
            let azimuth_deg = (az0 + g * trig.fraction[sequence][laser]).rem_euclid(360.0);
            let d = raw as f64 * VLP16_DISTANCE_UNIT;
            let (s, c) = azimuth_deg.to_radians().sin_cos();
            let xy = d * trig.cos_el[laser];
            f(Vlp16Return {
                packet: index,
                block: b as u8,
                sequence: sequence as u8,
                laser: laser as u8,
                range_m: d,
                azimuth_deg,
                block_azimuth,
                point: [(xy * c) as f32, (-xy * s) as f32, (d * trig.sin_el[laser]) as f32],
            });
        }
    }
    Ok(())
}

struct Vlp16Trig {
    sin_el: [f64; 16],
    cos_el: [f64; 16],
    fraction: [[f64; 16]; 2],
}

impl Vlp16Trig {
    fn new() -> Self {
        let mut t = Vlp16Trig { sin_el: [0.0; 16], cos_el: [0.0; 16], fraction: [[0.0; 16]; 2] };
        for (l, el) in VLP16_ELEVATION_DEG.iter().enumerate() {
            (t.sin_el[l], t.cos_el[l]) = el.to_radians().sin_cos();
            t.fraction[0][l] = firing_fraction(0, l);
            t.fraction[1][l] = firing_fraction(1, l);
        }
        t
    }
}

/// Every return of a `velodyne_msgs/VelodyneScan`, in packet, block and channel order;
/// returns the header's frame id.
pub fn decode_velodyne_returns(data: &[u8], mut f: impl FnMut(Vlp16Return)) -> SchemaResult<String> {
    let mut r = Ros1Reader::new(data, VELODYNE_SCAN);
    let h = header(&mut r)?;
    let n = r.array_len("packets", 8 + VLP16_PACKET_BYTES)?;
    let trig = Vlp16Trig::new();
    for i in 0..n {
        r.time("packets.stamp")?;
        let packet = r.take(VLP16_PACKET_BYTES, "packets.data")?;
        decode_vlp16_packet(packet, i as u32, &trig, &mut f)?;
    }
    r.finish()?;
    Ok(frame_name(h.frame_id).to_owned())
}

/// Turns raw VLP-16 packets into points in the sensor frame, in the ROS velodyne driver's
/// convention (x forward, y left, z up), by SPEC.md's decoding rule.
pub fn decode_velodyne_scan(data: &[u8]) -> SchemaResult<Cloud> {
    let mut points = Vec::new();
    let frame_id = decode_velodyne_returns(data, |ret| points.push(ret.point))?;
    Ok(Cloud { frame_id, points })
}

#[cfg(test)]
mod tests {
    use super::*;
    use dataset_schema::Ros1Writer;

    /// A `sensor_msgs/CameraInfo` as rosbag writes it: header, height, width, the distortion
    /// model and D, then K, R, P, binning and the ROI.
    fn camera_info(k: [f64; 9]) -> Vec<u8> {
        let mut w = Ros1Writer::new();
        w.u32(7);
        w.time(1_000_000_000);
        w.string("camera");
        w.u32(370);
        w.u32(1224);
        w.string("plumb_bob");
        w.u32(5);
        for v in [-0.37, 0.2, 0.0, 0.0, 0.0] {
            w.f64(v);
        }
        for v in k.iter().chain(&[0.0; 9]).chain(&[0.0; 12]) {
            w.f64(*v);
        }
        for _ in 0..6 {
            w.u32(0);
        }
        w.u8(0);
        w.into_inner()
    }

    /// A `sensor_msgs/PointCloud2` of one row: `fields` as (name, offset, datatype), each
    /// point's bytes from `point`.
    fn cloud(fields: &[(&str, u32, u8)], point_step: u32, big_endian: bool, points: &[[f32; 3]], point: impl Fn(&[f32; 3]) -> Vec<u8>) -> Vec<u8> {
        let mut w = Ros1Writer::new();
        w.u32(1);
        w.time(1_000_000_000);
        w.string("velodyne");
        w.u32(1);
        w.u32(points.len() as u32);
        w.u32(fields.len() as u32);
        for (name, offset, datatype) in fields {
            w.string(name);
            w.u32(*offset);
            w.u8(*datatype);
            w.u32(1);
        }
        w.u8(big_endian as u8);
        w.u32(point_step);
        w.u32(point_step * points.len() as u32);
        let data: Vec<u8> = points.iter().flat_map(&point).collect();
        w.bytes(&data);
        w.u8(1);
        w.into_inner()
    }

    #[test]
    fn every_field_layout_decodes_to_the_same_points() {
        let pts = [[1.5f32, -2.25, 0.125], [f32::NAN, 3.0, -0.5], [-7.75, 0.0, 1e-3]];
        // x, y, z side by side then intensity: the layout of every driver (the fast path).
        let packed = cloud(&[("x", 0, PF_FLOAT32), ("y", 4, PF_FLOAT32), ("z", 8, PF_FLOAT32), ("intensity", 12, PF_FLOAT32)], 16, false, &pts, |p| {
            [p[0], p[1], p[2], 9.0].iter().flat_map(|v| v.to_le_bytes()).collect()
        });
        // z first, an intensity between y and x.
        let shuffled = cloud(&[("z", 0, PF_FLOAT32), ("y", 4, PF_FLOAT32), ("x", 12, PF_FLOAT32)], 16, false, &pts, |p| {
            [p[2], p[1], 9.0, p[0]].iter().flat_map(|v| v.to_le_bytes()).collect()
        });
        // Big-endian doubles.
        let doubles = cloud(&[("x", 0, PF_FLOAT64), ("y", 8, PF_FLOAT64), ("z", 16, PF_FLOAT64)], 24, true, &pts, |p| {
            p.iter().flat_map(|v| (*v as f64).to_be_bytes()).collect()
        });
        let bits = |c: Cloud| c.points.iter().map(|p| p.map(f32::to_bits)).collect::<Vec<_>>();
        let want: Vec<[u32; 3]> = pts.iter().map(|p| p.map(f32::to_bits)).collect();
        for (name, data) in [("packed", packed), ("shuffled", shuffled), ("doubles", doubles)] {
            let c = decode_pointcloud2(&data).unwrap();
            assert_eq!(c.frame_id, "velodyne");
            assert_eq!(bits(c), want, "{name}");
        }
    }

    #[test]
    fn camera_info_gives_its_size_k_and_distortion() {
        let info = decode_camera_info(&camera_info([707.05, 0.0, 604.08, 0.0, 707.05, 180.51, 0.0, 0.0, 1.0]), "/cam/camera_info").unwrap();
        assert_eq!((info.width, info.height, info.fx, info.fy, info.cx, info.cy), (1224, 370, 707.05, 707.05, 604.08, 180.51));
        assert_eq!((info.distortion_model.as_str(), info.d.len(), info.topic.as_str()), ("plumb_bob", 5, "/cam/camera_info"));
        // An uncalibrated camera publishes K all zero: that is no model.
        let e = decode_camera_info(&camera_info([0.0; 9]), "/cam/camera_info").unwrap_err().to_string();
        assert!(e.contains("`K`") && e.contains("uncalibrated"), "{e}");
        let full = camera_info([707.05, 0.0, 604.08, 0.0, 707.05, 180.51, 0.0, 0.0, 1.0]);
        assert!(decode_camera_info(&full[..full.len() - 1], "/cam/camera_info").is_err());
    }
}
