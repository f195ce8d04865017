//! What a bag holds, from its index alone (no chunk is decompressed): the figures of
//! `rosbag info`, and how the bag fits each robot profile, with the settings that would make
//! it label when none fits. `salsa inspect bag` prints it.

use std::collections::BTreeMap;

use serde::Serialize;

use super::Bag;
use crate::config::Config;
use crate::label::{profile_fit, ProfileFit, CAMERA_TYPES, LIDAR_TYPES, ODOMETRY_TYPES};

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TopicInfo {
    pub topic: String,
    /// The message type; `a | b` when its connections carry different types.
    #[serde(rename = "type")]
    pub msg_type: String,
    pub md5sum: String,
    pub messages: u64,
    pub connections: u32,
    /// Messages per second over the topic's first to last record time.
    pub mean_rate_hz: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChunkInfo {
    pub count: u64,
    pub by_compression: BTreeMap<String, u64>,
    /// Chunks (in file order) that start before the one before them ends.
    pub overlapping: u64,
    /// Chunks (in file order) that start before the one before them starts.
    pub out_of_order: u64,
}

/// A suggestion: the flag and the config fragment that would make `salsa label` use the bag.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Suggestion {
    pub robot: String,
    pub args: String,
    pub config: String,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotInfo {
    /// The profile `--robot auto` picks, if any.
    pub detected: Option<String>,
    /// The profile a label run would use, if one fits: detected, or the only one that fits.
    pub matches: Option<String>,
    pub profiles: Vec<ProfileFit>,
    /// When no profile fits: per profile, what would make it fit (empty when the bag lacks a
    /// camera or odometry topic of any name).
    pub suggestions: Vec<Suggestion>,
    /// What no setting can supply.
    pub lacking: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BagInfo {
    pub path: String,
    pub version: &'static str,
    pub size_bytes: u64,
    pub start_ns: i64,
    pub end_ns: i64,
    pub duration_s: f64,
    pub messages: u64,
    pub chunks: ChunkInfo,
    pub topics: Vec<TopicInfo>,
    pub robot: RobotInfo,
}

impl BagInfo {
    pub fn of(bag: &Bag, config: &Config) -> BagInfo {
        let start_ns = bag.index.first().map_or(0, |e| e.time_ns);
        let end_ns = bag.index.last().map_or(0, |e| e.time_ns);
        let mut per_conn: BTreeMap<u32, (u64, i64, i64)> = BTreeMap::new();
        for e in &bag.index {
            let s = per_conn.entry(e.conn).or_insert((0, i64::MAX, i64::MIN));
            s.0 += 1;
            s.1 = s.1.min(e.time_ns);
            s.2 = s.2.max(e.time_ns);
        }
        let mut by_topic: BTreeMap<&str, Vec<&super::Connection>> = BTreeMap::new();
        for c in &bag.connections {
            by_topic.entry(c.topic.as_str()).or_default().push(c);
        }
        let topics = by_topic
            .into_iter()
            .map(|(topic, conns)| {
                let mut types: Vec<&str> = conns.iter().map(|c| c.msg_type.as_str()).collect();
                types.dedup();
                let mut md5s: Vec<&str> = conns.iter().map(|c| c.md5sum.as_str()).collect();
                md5s.dedup();
                let (mut n, mut first, mut last) = (0u64, i64::MAX, i64::MIN);
                for c in &conns {
                    if let Some(&(k, a, b)) = per_conn.get(&c.id) {
                        n += k;
                        first = first.min(a);
                        last = last.max(b);
                    }
                }
                let mean_rate_hz = (n >= 2 && last > first).then(|| (n - 1) as f64 / ((last - first) as f64 / 1e9));
                TopicInfo {
                    topic: topic.to_owned(),
                    msg_type: types.join(" | "),
                    md5sum: md5s.join(" | "),
                    messages: n,
                    connections: conns.len() as u32,
                    mean_rate_hz,
                }
            })
            .collect();

        let mut chunks = ChunkInfo { count: bag.chunks.len() as u64, by_compression: BTreeMap::new(), overlapping: 0, out_of_order: 0 };
        let mut in_file: Vec<_> = bag.chunks.iter().collect();
        in_file.sort_by_key(|c| c.offset);
        for c in &in_file {
            *chunks.by_compression.entry(c.compression.as_str().to_owned()).or_default() += 1;
        }
        for w in in_file.windows(2) {
            chunks.overlapping += (w[1].start_ns < w[0].end_ns) as u64;
            chunks.out_of_order += (w[1].start_ns < w[0].start_ns) as u64;
        }

        BagInfo {
            path: bag.path.display().to_string(),
            version: "2.0",
            size_bytes: bag.file_len(),
            start_ns,
            end_ns,
            duration_s: (end_ns - start_ns) as f64 / 1e9,
            messages: bag.index.len() as u64,
            chunks,
            topics,
            robot: robot_info(bag, config),
        }
    }
}

fn robot_info(bag: &Bag, config: &Config) -> RobotInfo {
    let detected = crate::label::detect_robot(bag, config).ok().map(|p| p.name.clone());
    let profiles: Vec<ProfileFit> = [&config.robot.jackal, &config.robot.spot].into_iter().map(|p| profile_fit(bag, p)).collect();
    let matches = match &detected {
        Some(d) => profiles.iter().find(|f| &f.robot == d && f.labels()).map(|f| f.robot.clone()),
        None => None,
    };
    let mut info = RobotInfo { detected, matches, profiles, suggestions: Vec::new(), lacking: Vec::new() };
    if info.matches.is_some() {
        return info;
    }
    // Topics of the right type under other names, which a profile's topic list could name.
    let of_types = |types: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = bag.connections.iter().filter(|c| types.contains(&c.msg_type.as_str())).map(|c| c.topic.clone()).collect();
        v.dedup();
        v
    };
    let (cameras, odometry, lidars) = (of_types(CAMERA_TYPES), of_types(ODOMETRY_TYPES), of_types(LIDAR_TYPES));
    for (role, found, types) in [("camera", &cameras, CAMERA_TYPES), ("odometry", &odometry, ODOMETRY_TYPES)] {
        if found.is_empty() {
            info.lacking.push(format!("no {role} topic of any name ({}): this bag cannot be labelled", types.join(" or ")));
        }
    }
    if !info.lacking.is_empty() {
        return info;
    }
    for fit in &info.profiles {
        let mut lines = Vec::new();
        let quoted = |t: &str| format!("[{t:?}]");
        if fit.camera.is_none() {
            lines.push(format!("camera_topics = {}", quoted(&cameras[0])));
        }
        if fit.odometry.is_none() {
            lines.push(format!("odometry_topics = {}", quoted(&odometry[0])));
        }
        if fit.lidar.is_none() {
            if let Some(l) = lidars.first() {
                lines.push(format!("lidar_topics = {}", quoted(l)));
            }
        }
        let config = if lines.is_empty() { String::new() } else { format!("[robot.{}]\n{}\n", fit.robot, lines.join("\n")) };
        info.suggestions.push(Suggestion { robot: fit.robot.clone(), args: format!("--robot {}", fit.robot), config });
    }
    info
}

/// `YYYY-MM-DD hh:mm:ss.mmm` (UTC) of a time in nanoseconds since the epoch.
pub fn utc(ns: i64) -> String {
    let secs = ns.div_euclid(1_000_000_000);
    let ms = ns.rem_euclid(1_000_000_000) / 1_000_000;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Days since 1970-01-01 to a civil date (proleptic Gregorian).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + (month <= 2) as i64;
    format!("{year:04}-{month:02}-{day:02} {:02}:{:02}:{:02}.{ms:03}", rem / 3600, rem % 3600 / 60, rem % 60)
}

#[cfg(test)]
mod tests {
    use super::utc;

    #[test]
    fn utc_dates() {
        assert_eq!(utc(0), "1970-01-01 00:00:00.000");
        // `date -u -d @1634000000`: Tue Oct 12 00:53:20 UTC 2021.
        assert_eq!(utc(1_634_000_000_123_000_000), "2021-10-12 00:53:20.123");
        assert_eq!(utc(951_782_400_000_000_000), "2000-02-29 00:00:00.000");
    }
}
