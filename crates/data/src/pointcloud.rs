//! The `foxglove.PointCloud` message: its protobuf encoding and its column form.
//!
//! A point cloud is a packed byte array (`data`, `point_stride` bytes per point) described
//! by `fields`. We always write little-endian FLOAT32 fields `x, y, z` first and then the
//! caller's named per-point floats, but decode whatever field order and offsets a message
//! declares.
//!
//! The schema and the encoding are the Foxglove SDK's (`foxglove::messages::PointCloud`,
//! prost), byte for byte what the hand-written encoder this replaced wrote. Decoding stays
//! ours: the SDK's `Timestamp` holds `u32` seconds where the schema's
//! `google.protobuf.Timestamp` has `int64`, so a foreign file's negative or far-future
//! time would decode silently wrapped; ours refuses it, naming the field.

use foxglove::messages::packed_element_field::NumericType;

use crate::protobuf::{Decoder, Value};

/// MCAP schema name: the fully qualified protobuf message name, as Foxglove expects.
pub const SCHEMA_NAME: &str = "foxglove.PointCloud";
/// The latest time a `foxglove.Timestamp` holds (its seconds are `u32`), in nanoseconds.
pub const MAX_TIME_NS: u64 = (u32::MAX as u64 + 1) * 1_000_000_000 - 1;
/// MCAP schema encoding: `data` is a serialized `google.protobuf.FileDescriptorSet`.
pub const SCHEMA_ENCODING: &str = "protobuf";
/// MCAP message encoding of the channels.
pub const MESSAGE_ENCODING: &str = "protobuf";
/// The frame every cloud is expressed in (identity pose).
pub const FRAME_ID: &str = "world";
/// `foxglove.PackedElementField.NumericType.FLOAT32`.
pub const FLOAT32: u32 = 7;
/// The position fields, always present, in this order at offsets 0, 4, 8.
pub const POSITION_FIELDS: [&str; 3] = ["x", "y", "z"];

/// `foxglove.PackedElementField`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PackedElementField {
    pub name: String,
    /// Byte offset within one point.
    pub offset: u32,
    /// A `NumericType` value (FLOAT32 = 7).
    pub numeric_type: u32,
}

/// `foxglove.Pose`: position and orientation quaternion `[x, y, z, w]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub position: [f64; 3],
    pub orientation: [f64; 4],
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        position: [0.0; 3],
        orientation: [0.0, 0.0, 0.0, 1.0],
    };
}

impl Default for Pose {
    /// The protobuf default (all zero), which is what an absent `pose` decodes to.
    fn default() -> Self {
        Pose {
            position: [0.0; 3],
            orientation: [0.0; 4],
        }
    }
}

/// `foxglove.PointCloud`, field for field.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloud {
    /// `google.protobuf.Timestamp.seconds`.
    pub timestamp_sec: i64,
    /// `google.protobuf.Timestamp.nanos`, in `0..1_000_000_000`.
    pub timestamp_nsec: i32,
    pub frame_id: String,
    pub pose: Pose,
    pub point_stride: u32,
    pub fields: Vec<PackedElementField>,
    pub data: Vec<u8>,
}

/// One decoded frame in column form, as `read_point_clouds` returns it.
#[derive(Debug, Clone, PartialEq)]
pub struct PointCloudFrame {
    /// Simulation time in seconds (`time_ns / 1e9`).
    pub time_s: f64,
    /// Simulation time in nanoseconds, exactly as stored.
    pub time_ns: u64,
    pub positions: Vec<[f32; 3]>,
    /// The non-position fields in the order the message declares them.
    pub fields: Vec<(String, Vec<f32>)>,
}

impl PointCloudFrame {
    /// The column named `name`, if the frame has it.
    pub fn field(&self, name: &str) -> Option<&[f32]> {
        self.fields
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_slice())
    }
}

/// Seconds to whole nanoseconds, rounded to nearest; `None` if negative, not finite or
/// past `u64::MAX` ns (about 584 years).
pub fn seconds_to_ns(time_s: f64) -> Option<u64> {
    let ns = (time_s * 1e9).round();
    // 2^64 is exactly representable; anything at or above it does not fit.
    (0.0..18_446_744_073_709_551_616.0)
        .contains(&ns)
        .then_some(ns as u64)
}

/// Nanoseconds to seconds, correctly rounded below 2^53 ns (104 days). It inverts
/// `seconds_to_ns` exactly for every time that is the nearest f64 to a whole number of
/// nanoseconds (e.g. `k as f64 / 50.0`), because `t * 1e9` then lies within 0.5 of it.
pub fn ns_to_seconds(ns: u64) -> f64 {
    ns as f64 / 1e9
}

fn numeric_type_name(t: u32) -> &'static str {
    i32::try_from(t)
        .ok()
        .and_then(|t| NumericType::try_from(t).ok())
        .map_or("an unknown type", |t| t.as_str_name())
}

/// The schema record of every point-cloud channel: `(name, encoding, data)`, data the
/// serialized `FileDescriptorSet` of `foxglove/PointCloud.proto` and its imports, as the
/// Foxglove SDK ships it.
pub fn schema() -> (&'static str, &'static str, std::borrow::Cow<'static, [u8]>) {
    let s = <foxglove::messages::PointCloud as foxglove::Encode>::get_schema()
        .expect("foxglove.PointCloud has a schema");
    debug_assert_eq!(
        (s.name.as_str(), s.encoding.as_str()),
        (SCHEMA_NAME, SCHEMA_ENCODING)
    );
    (SCHEMA_NAME, SCHEMA_ENCODING, s.data)
}

/// Why a point cloud could not be packed, encoded or read: names the field.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct PointCloudError(pub String);

impl PointCloud {
    /// Packs positions and named per-point columns into a cloud in frame "world" with the
    /// identity pose: `x, y, z` at offsets 0, 4, 8, then the columns in order, all FLOAT32.
    pub fn from_columns(
        time_ns: u64,
        positions: &[[f32; 3]],
        columns: &[(&str, &[f32])],
    ) -> Result<Self, PointCloudError> {
        Self::from_columns_str(time_ns, positions, columns).map_err(PointCloudError)
    }

    /// The timestamp in nanoseconds, or an error if it is negative or not normalised.
    pub fn time_ns(&self) -> Result<u64, PointCloudError> {
        self.time_ns_str().map_err(PointCloudError)
    }

    /// Unpacks the cloud into positions and the other FLOAT32 columns.
    pub fn to_frame(&self) -> Result<PointCloudFrame, PointCloudError> {
        self.to_frame_str().map_err(PointCloudError)
    }

    /// The protobuf `foxglove.PointCloud` bytes.
    pub fn encode(&self) -> Result<Vec<u8>, PointCloudError> {
        self.encode_str().map_err(PointCloudError)
    }

    /// Decodes a protobuf `foxglove.PointCloud`, fields in any order; unknown fields are
    /// skipped.
    pub fn decode(bytes: &[u8]) -> Result<Self, PointCloudError> {
        Self::decode_str(bytes).map_err(PointCloudError)
    }
}

impl PointCloud {
    /// Packs positions and named per-point columns into a cloud in frame "world" with the
    /// identity pose: `x, y, z` at offsets 0, 4, 8, then the columns in order, all FLOAT32.
    fn from_columns_str(
        time_ns: u64,
        positions: &[[f32; 3]],
        columns: &[(&str, &[f32])],
    ) -> Result<Self, String> {
        if time_ns > MAX_TIME_NS {
            return Err(format!(
                "time {time_ns} ns is past what foxglove.Timestamp holds (2^32 s)"
            ));
        }
        let n = positions.len();
        let mut fields: Vec<PackedElementField> = Vec::with_capacity(3 + columns.len());
        for (i, name) in POSITION_FIELDS
            .iter()
            .chain(columns.iter().map(|(name, _)| name))
            .enumerate()
        {
            if name.is_empty() {
                return Err("a per-point field has an empty name".into());
            }
            if fields.iter().any(|f| f.name == *name) {
                return Err(format!(
                    "per-point field `{name}` given twice (x, y, z are the positions)"
                ));
            }
            fields.push(PackedElementField {
                name: name.to_string(),
                offset: u32::try_from(4 * i).map_err(|_| "too many fields")?,
                numeric_type: FLOAT32,
            });
        }
        for (name, column) in columns {
            if column.len() != n {
                return Err(format!(
                    "per-point field `{name}` has {} values, expected one per point ({n})",
                    column.len()
                ));
            }
        }
        let stride = 4 * fields.len();
        let mut data = vec![0u8; n * stride];
        for (i, point) in data.chunks_exact_mut(stride).enumerate() {
            let values = positions[i]
                .iter()
                .copied()
                .chain(columns.iter().map(|(_, c)| c[i]));
            for (slot, v) in point.chunks_exact_mut(4).zip(values) {
                slot.copy_from_slice(&v.to_le_bytes());
            }
        }
        Ok(PointCloud {
            timestamp_sec: (time_ns / 1_000_000_000) as i64,
            timestamp_nsec: (time_ns % 1_000_000_000) as i32,
            frame_id: FRAME_ID.to_string(),
            pose: Pose::IDENTITY,
            point_stride: stride as u32,
            fields,
            data,
        })
    }

    /// The timestamp in nanoseconds, or an error if it is negative or not normalised.
    fn time_ns_str(&self) -> Result<u64, String> {
        let (s, ns) = (self.timestamp_sec, self.timestamp_nsec);
        if s < 0 || !(0..1_000_000_000).contains(&ns) {
            return Err(format!(
                "timestamp {s} s {ns} ns is not a non-negative time"
            ));
        }
        (s as u64)
            .checked_mul(1_000_000_000)
            .and_then(|t| t.checked_add(ns as u64))
            .ok_or_else(|| format!("timestamp {s} s does not fit in u64 nanoseconds"))
    }

    /// Unpacks the cloud into positions and the other FLOAT32 columns.
    fn to_frame_str(&self) -> Result<PointCloudFrame, String> {
        let stride = self.point_stride as usize;
        let n = match (stride, self.data.len()) {
            (_, 0) => 0,
            (0, len) => return Err(format!("point_stride is 0 but data has {len} bytes")),
            (s, len) if len % s != 0 => {
                return Err(format!(
                    "data has {len} bytes, not a multiple of point_stride {s}"
                ));
            }
            (s, len) => len / s,
        };
        let column = |f: &PackedElementField| -> Result<Vec<f32>, String> {
            if f.numeric_type != FLOAT32 {
                return Err(format!(
                    "field `{}` is {}, expected FLOAT32",
                    f.name,
                    numeric_type_name(f.numeric_type)
                ));
            }
            let off = f.offset as usize;
            if off + 4 > stride {
                return Err(format!(
                    "field `{}` at offset {off} does not fit in point_stride {stride}",
                    f.name
                ));
            }
            Ok(self
                .data
                .chunks_exact(stride)
                .map(|p| f32::from_le_bytes(p[off..off + 4].try_into().expect("4 bytes")))
                .collect())
        };
        let mut xyz: [Option<Vec<f32>>; 3] = [None, None, None];
        let mut fields = Vec::new();
        for f in &self.fields {
            match POSITION_FIELDS.iter().position(|&p| p == f.name) {
                Some(axis) => xyz[axis] = Some(column(f)?),
                None => fields.push((f.name.clone(), column(f)?)),
            }
        }
        let [Some(x), Some(y), Some(z)] = xyz else {
            return Err("point cloud lacks one of the position fields x, y, z".into());
        };
        let positions = (0..n).map(|i| [x[i], y[i], z[i]]).collect();
        let time_ns = self.time_ns_str()?;
        Ok(PointCloudFrame {
            time_s: ns_to_seconds(time_ns),
            time_ns,
            positions,
            fields,
        })
    }

    /// Protobuf encoding, by the Foxglove SDK (prost): zero scalars are left out, as
    /// proto3 does; the `timestamp` and `pose` sub-messages are always written so their
    /// presence is explicit. An error for a time the schema's Timestamp cannot hold (see
    /// [`MAX_TIME_NS`]) or a numeric type past `i32`.
    fn encode_str(&self) -> Result<Vec<u8>, String> {
        use foxglove::messages as fx;
        let (sec, nsec) = (self.timestamp_sec, self.timestamp_nsec);
        let timestamp = u32::try_from(sec)
            .ok()
            .zip(u32::try_from(nsec).ok())
            .and_then(|(s, n)| fx::Timestamp::new_checked(s, n))
            .ok_or_else(|| format!("timestamp {sec} s {nsec} ns is outside foxglove.Timestamp"))?;
        let [x, y, z] = self.pose.position;
        let [qx, qy, qz, qw] = self.pose.orientation;
        let fields = (self.fields.iter())
            .map(|f| {
                Ok(fx::PackedElementField {
                    name: f.name.clone(),
                    offset: f.offset,
                    r#type: i32::try_from(f.numeric_type)
                        .map_err(|_| format!("field `{}`: numeric type too large", f.name))?,
                })
            })
            .collect::<Result<_, String>>()?;
        let message = fx::PointCloud {
            timestamp: Some(timestamp),
            frame_id: self.frame_id.clone(),
            pose: Some(fx::Pose {
                position: Some(fx::Vector3 { x, y, z }),
                orientation: Some(fx::Quaternion {
                    x: qx,
                    y: qy,
                    z: qz,
                    w: qw,
                }),
            }),
            point_stride: self.point_stride,
            fields,
            data: foxglove::bytes::Bytes::copy_from_slice(&self.data),
        };
        let mut buf = Vec::with_capacity(self.data.len() + 256);
        foxglove::Encode::encode(&message, &mut buf).map_err(|e| e.to_string())?;
        Ok(buf)
    }

    /// Decodes a protobuf `foxglove.PointCloud`, fields in any order; unknown fields are
    /// skipped so newer Foxglove additions (uuid, lineage) do not break reading.
    fn decode_str(bytes: &[u8]) -> Result<Self, String> {
        let mut pc = PointCloud::default();
        for f in Decoder::new(bytes) {
            match f? {
                (1, Value::Len(b)) => {
                    for g in Decoder::new(b) {
                        match g? {
                            (1, Value::Varint(v)) => pc.timestamp_sec = v as i64,
                            (2, Value::Varint(v)) => pc.timestamp_nsec = v as i64 as i32,
                            (n, v) => expect_unknown("timestamp", n, v, &[1, 2])?,
                        }
                    }
                }
                (2, Value::Len(b)) => {
                    pc.frame_id = String::from_utf8(b.to_vec())
                        .map_err(|_| "frame_id is not UTF-8".to_string())?;
                }
                (3, Value::Len(b)) => pc.pose = decode_pose(b)?,
                (4, Value::Fixed32(b)) => pc.point_stride = u32::from_le_bytes(b),
                (5, Value::Len(b)) => pc.fields.push(decode_field(b)?),
                (6, Value::Len(b)) => pc.data = b.to_vec(),
                (n, v) => expect_unknown("PointCloud", n, v, &[1, 2, 3, 4, 5, 6])?,
            }
        }
        Ok(pc)
    }
}

/// Accepts an unknown field, rejects a known field number with the wrong wire type.
fn expect_unknown(msg: &str, n: u32, v: Value<'_>, known: &[u32]) -> Result<(), String> {
    if known.contains(&n) {
        Err(format!(
            "{msg} field {n} has wire type {}, which its schema does not allow",
            v.wire_name()
        ))
    } else {
        Ok(())
    }
}

fn decode_doubles(msg: &str, b: &[u8], out: &mut [f64]) -> Result<(), String> {
    for g in Decoder::new(b) {
        match g? {
            (n, Value::Fixed64(v)) if (1..=out.len() as u32).contains(&n) => {
                out[n as usize - 1] = f64::from_le_bytes(v)
            }
            (n, v) => {
                let known: Vec<u32> = (1..=out.len() as u32).collect();
                expect_unknown(msg, n, v, &known)?
            }
        }
    }
    Ok(())
}

fn decode_pose(b: &[u8]) -> Result<Pose, String> {
    let mut pose = Pose::default();
    for g in Decoder::new(b) {
        match g? {
            (1, Value::Len(v)) => decode_doubles("Vector3", v, &mut pose.position)?,
            (2, Value::Len(q)) => decode_doubles("Quaternion", q, &mut pose.orientation)?,
            (n, v) => expect_unknown("Pose", n, v, &[1, 2])?,
        }
    }
    Ok(pose)
}

fn decode_field(b: &[u8]) -> Result<PackedElementField, String> {
    let mut f = PackedElementField {
        name: String::new(),
        offset: 0,
        numeric_type: 0,
    };
    for g in Decoder::new(b) {
        match g? {
            (1, Value::Len(s)) => {
                f.name = String::from_utf8(s.to_vec())
                    .map_err(|_| "PackedElementField name is not UTF-8".to_string())?
            }
            (2, Value::Fixed32(o)) => f.offset = u32::from_le_bytes(o),
            (3, Value::Varint(t)) => f.numeric_type = t as u32,
            (n, v) => expect_unknown("PackedElementField", n, v, &[1, 2, 3])?,
        }
    }
    Ok(f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protobuf::Encoder;

    #[test]
    fn columns_round_trip_bitwise() {
        let positions = [[1.0, -2.0, 3.5], [f32::MIN_POSITIVE, -0.0, 1e30]];
        let speed = [0.25, f32::from_bits(0x7fc0_1234)]; // a NaN with a payload
        let pc = PointCloud::from_columns(1_500_000_001, &positions, &[("speed", &speed)]).unwrap();
        assert_eq!(pc.point_stride, 16);
        assert_eq!(pc.fields[3].offset, 12);
        let back = PointCloud::decode(&pc.encode().unwrap()).unwrap();
        assert_eq!(back, pc);
        let frame = back.to_frame().unwrap();
        assert_eq!(frame.time_ns, 1_500_000_001);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(frame.positions.as_flattened()),
            bits(positions.as_flattened())
        );
        assert_eq!(bits(frame.field("speed").unwrap()), bits(&speed));
    }

    /// The encoding the hand-written encoder wrote before the SDK's replaced it, field by
    /// field: the files written since must not differ by a byte.
    fn hand_encoding(pc: &PointCloud) -> Vec<u8> {
        let doubles = |e: &mut Encoder, v: &[f64]| {
            for (i, &v) in v.iter().enumerate() {
                if v.to_bits() != 0 {
                    e.double(i as u32 + 1, v);
                }
            }
        };
        let mut e = Encoder::new();
        e.message(1, |t| {
            if pc.timestamp_sec != 0 {
                t.varint(1, pc.timestamp_sec as u64);
            }
            if pc.timestamp_nsec != 0 {
                t.varint(2, i64::from(pc.timestamp_nsec) as u64);
            }
        });
        if !pc.frame_id.is_empty() {
            e.string(2, &pc.frame_id);
        }
        e.message(3, |p| {
            p.message(1, |v| doubles(v, &pc.pose.position));
            p.message(2, |q| doubles(q, &pc.pose.orientation));
        });
        if pc.point_stride != 0 {
            e.fixed32(4, pc.point_stride);
        }
        for f in &pc.fields {
            e.message(5, |m| {
                if !f.name.is_empty() {
                    m.string(1, &f.name);
                }
                if f.offset != 0 {
                    m.fixed32(2, f.offset);
                }
                if f.numeric_type != 0 {
                    m.varint(3, u64::from(f.numeric_type));
                }
            });
        }
        if !pc.data.is_empty() {
            e.bytes(6, &pc.data);
        }
        e.into_bytes()
    }

    #[test]
    fn sdk_encoding_is_the_hand_encoding_byte_for_byte() {
        let mut rng = lf_scene::rng::SplitMix64::new(28);
        let names = ["speed", "vx", "vy", "vz", "nx"];
        for case in 0..500u64 {
            let n = (rng.next_u64() % 200) as usize;
            let time_ns = match case {
                0 => 0,
                1 => 999_999_999,
                2 => 1_000_000_000,
                3 => MAX_TIME_NS,
                _ => rng.next_u64() % MAX_TIME_NS,
            };
            // Any bits: NaNs, infinities, -0.0 and subnormals travel as they are.
            let mut f = || f32::from_bits(rng.next_u64() as u32);
            let positions: Vec<[f32; 3]> = (0..n).map(|_| [f(), f(), f()]).collect();
            let k = case as usize % (names.len() + 1);
            let cols: Vec<Vec<f32>> = (0..k).map(|_| (0..n).map(|_| f()).collect()).collect();
            let columns: Vec<(&str, &[f32])> =
                (0..k).map(|i| (names[i], cols[i].as_slice())).collect();
            let pc = PointCloud::from_columns(time_ns, &positions, &columns).unwrap();
            let sdk = pc.encode().unwrap();
            assert_eq!(
                sdk,
                hand_encoding(&pc),
                "case {case}: {n} points, {k} columns"
            );
            assert_eq!(PointCloud::decode(&sdk).unwrap(), pc);
        }
    }

    #[test]
    fn times_past_foxglove_timestamp_are_refused() {
        let err = PointCloud::from_columns(MAX_TIME_NS + 1, &[], &[]).unwrap_err();
        assert!(err.0.contains("2^32 s"), "{err}");
        let mut pc = PointCloud::from_columns(0, &[], &[]).unwrap();
        pc.timestamp_sec = -1;
        assert!(pc.encode().unwrap_err().0.contains("-1 s"));
    }

    /// The SDK's schema: the same six files and message definitions the hand-built
    /// descriptors had (and Foxglove publishes), each file after the files it imports.
    #[test]
    fn schema_is_foxglove_point_cloud_with_its_imports_first() {
        let (name, encoding, data) = schema();
        assert_eq!((name, encoding), ("foxglove.PointCloud", "protobuf"));
        let mut files: Vec<(String, Vec<String>)> = Vec::new();
        for f in Decoder::new(&data) {
            let (1, Value::Len(file)) = f.unwrap() else {
                panic!("FileDescriptorSet.file expected")
            };
            let (mut name, mut deps) = (String::new(), Vec::new());
            for g in Decoder::new(file) {
                match g.unwrap() {
                    (1, Value::Len(n)) => name = String::from_utf8(n.to_vec()).unwrap(),
                    (3, Value::Len(d)) => deps.push(String::from_utf8(d.to_vec()).unwrap()),
                    _ => {}
                }
            }
            for d in &deps {
                assert!(
                    files.iter().any(|(n, _)| n == d),
                    "{name} before its import {d}"
                );
            }
            files.push((name, deps));
        }
        let mut names: Vec<&str> = files.iter().map(|(n, _)| n.as_str()).collect();
        names.sort();
        assert_eq!(
            names,
            [
                "foxglove/PackedElementField.proto",
                "foxglove/PointCloud.proto",
                "foxglove/Pose.proto",
                "foxglove/Quaternion.proto",
                "foxglove/Vector3.proto",
                "google/protobuf/timestamp.proto",
            ]
        );
        assert_eq!(files.last().unwrap().0, "foxglove/PointCloud.proto");
    }

    #[test]
    fn decodes_fields_in_any_order_and_skips_unknown() {
        let pc = PointCloud::from_columns(7, &[[1.0, 2.0, 3.0]], &[]).unwrap();
        // Hand-build the same message with fields reversed and an unknown field 100.
        let mut e = Encoder::new();
        e.string(100, "uuid");
        e.bytes(6, &pc.data);
        for f in pc.fields.iter().rev() {
            e.message(5, |m| {
                m.varint(3, u64::from(f.numeric_type));
                m.fixed32(2, f.offset);
                m.string(1, &f.name);
            });
        }
        e.fixed32(4, pc.point_stride);
        e.message(3, |p| {
            p.message(2, |q| q.double(4, 1.0));
            p.message(1, |_| {});
        });
        e.string(2, FRAME_ID);
        e.message(1, |t| t.varint(2, 7));
        let mut back = PointCloud::decode(&e.into_bytes()).unwrap();
        back.fields.reverse();
        assert_eq!(back, pc);
    }

    #[test]
    fn rejects_mismatched_columns_and_duplicate_names() {
        let p = [[0.0f32; 3]; 2];
        let err = PointCloud::from_columns(0, &p, &[("speed", &[1.0])]).unwrap_err();
        assert!(err.0.contains("speed") && err.0.contains("(2)"), "{err}");
        let err = PointCloud::from_columns(0, &p, &[("x", &[1.0, 2.0])]).unwrap_err();
        assert!(err.0.contains("`x`"), "{err}");
    }

    #[test]
    fn time_conversion_is_exact_for_frame_times() {
        for k in 0..10_000u64 {
            let t = k as f64 / 50.0;
            let ns = seconds_to_ns(t).unwrap();
            assert_eq!(ns, k * 20_000_000);
            assert_eq!(ns_to_seconds(ns).to_bits(), t.to_bits());
        }
        assert_eq!(seconds_to_ns(-1.0), None);
        assert_eq!(seconds_to_ns(f64::NAN), None);
        assert_eq!(seconds_to_ns(1e12), None);
    }
}
