//! A frame's people in formats 1.x and 2.x: `salsa_msgs/FramePeople` then carried them as
//! JSON text (`people_json`, `dropped_json`), with each person's verdicts and objects as
//! maps keyed by pair variant. Format 3.0 stores them as typed messages (`work::Person`);
//! this module reads the older form into those messages, so every verb reads one type
//! whatever the dataset's version, and writes it for `[build] pair_format = "1.1"`.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::pairs::{DroppedPair, FramePeople};
use crate::work::{PlacedObject, Verdict};
use crate::{SchemaError, SchemaResult};

/// Which layout a `salsa_msgs/FramePeople` message has, from the format version of its file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeopleLayout {
    /// Formats 1.x and 2.x: people and dropped pairs as JSON text.
    Json,
    /// Format 3.0 on: typed messages.
    Typed,
}

impl PeopleLayout {
    /// The layout of a file of format `version` (none: written by this version).
    pub fn of_version(version: Option<&str>) -> Self {
        match version.and_then(crate::metadata::major_version) {
            Some(major) if major < 3 => PeopleLayout::Json,
            _ => PeopleLayout::Typed,
        }
    }
}

crate::ros1_records! {
    /// What the workers found in one frame (formats 1.x and 2.x).
    message FramePeopleJson ("salsa_msgs/FramePeople", align 28) {
        bag: String,
        frame_index: u32,
        stamp_ns: i64,
        status: u8,
        reason: String,
        people_json: String,
        pairs_made: u32,
        pairs_verified: u32,
        dropped_json: String,
        worker_id: String,
        attempts: u32,
    }
}

impl crate::record::Invariants for FramePeopleJson {}

/// A person as the JSON of formats 1.x and 2.x wrote it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
struct PersonJson {
    #[serde(rename = "box")]
    bbox: [f64; 4],
    score: f64,
    relevant: bool,
    #[serde(default)]
    reason: Option<String>,
    #[serde(default)]
    ground: Option<[f64; 2]>,
    #[serde(default)]
    path_distance: Option<f64>,
    #[serde(default)]
    ground_source: Option<String>,
    #[serde(default)]
    placement: Option<String>,
    #[serde(default)]
    lidar_distance: Option<f64>,
    #[serde(default)]
    camera_distance: Option<f64>,
    #[serde(default)]
    disagreement: Option<f64>,
    #[serde(default)]
    feet_visible: Option<bool>,
    #[serde(default)]
    contact_px: Option<[f64; 2]>,
    #[serde(default)]
    contact_source: Option<String>,
    /// Per variant, per judge.
    #[serde(default, skip_serializing_if = "Ordered::is_empty")]
    judged: Ordered<Ordered<VerdictJson>>,
    /// Per variant.
    #[serde(default, skip_serializing_if = "Ordered::is_empty")]
    objects: Ordered<ObjectJson>,
}

/// A JSON object's entries in the order its text has them: the workers wrote each person's
/// maps in the order they made the pairs and asked the judges, the order 3.0's lists keep.
#[derive(Debug, Clone, PartialEq)]
struct Ordered<V>(Vec<(String, V)>);

impl<V> Default for Ordered<V> {
    fn default() -> Self {
        Ordered(Vec::new())
    }
}

impl<V> Ordered<V> {
    fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

impl<'de, V: Deserialize<'de>> Deserialize<'de> for Ordered<V> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Entries<V>(std::marker::PhantomData<V>);
        impl<'de, V: Deserialize<'de>> serde::de::Visitor<'de> for Entries<V> {
            type Value = Ordered<V>;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a JSON object")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
                let mut entries = Vec::new();
                while let Some(entry) = map.next_entry()? {
                    entries.push(entry);
                }
                Ok(Ordered(entries))
            }
        }
        d.deserialize_map(Entries(std::marker::PhantomData))
    }
}

impl<V: Serialize> Serialize for Ordered<V> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_map(self.0.iter().map(|(k, v)| (k, v)))
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct VerdictJson {
    role: String,
    person: bool,
    score: f64,
}

/// What was drawn; builds of 2.0 recorded fewer of these, so a missing measure is unknown.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct ObjectJson {
    category: String,
    #[serde(default = "unknown")]
    height_m: f64,
    #[serde(default = "unknown")]
    height_px: f64,
    #[serde(default = "unknown")]
    distance_m: f64,
    #[serde(default)]
    source: String,
}

fn unknown() -> f64 {
    f64::NAN
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct DroppedJson {
    #[serde(default)]
    pair_id: String,
    variant: String,
    reason: String,
}

impl From<PersonJson> for crate::work::Person {
    fn from(p: PersonJson) -> Self {
        let judged = p
            .judged
            .0
            .into_iter()
            .flat_map(|(variant, judges)| {
                judges.0.into_iter().map(move |(judge, v)| Verdict { variant: variant.clone(), judge, role: v.role, person: v.person, score: v.score })
            })
            .collect();
        let objects = p
            .objects
            .0
            .into_iter()
            .map(|(variant, o)| PlacedObject {
                variant,
                category: o.category,
                height_m: o.height_m,
                height_px: o.height_px,
                distance_m: o.distance_m,
                source: o.source,
            })
            .collect();
        crate::work::Person {
            r#box: p.bbox,
            score: p.score,
            relevant: p.relevant,
            reason: p.reason,
            ground: p.ground,
            path_distance: p.path_distance,
            ground_source: p.ground_source,
            placement: p.placement,
            lidar_distance: p.lidar_distance,
            camera_distance: p.camera_distance,
            disagreement: p.disagreement,
            feet_visible: p.feet_visible,
            contact_px: p.contact_px,
            contact_source: p.contact_source,
            judged,
            objects,
        }
    }
}

impl From<&crate::work::Person> for PersonJson {
    fn from(p: &crate::work::Person) -> Self {
        let mut judged: Ordered<Ordered<VerdictJson>> = Ordered::default();
        for v in &p.judged {
            let verdict = (v.judge.clone(), VerdictJson { role: v.role.clone(), person: v.person, score: v.score });
            match judged.0.iter_mut().find(|(variant, _)| *variant == v.variant) {
                Some((_, judges)) => judges.0.push(verdict),
                None => judged.0.push((v.variant.clone(), Ordered(vec![verdict]))),
            }
        }
        let objects = p
            .objects
            .iter()
            .map(|o| {
                let json = ObjectJson {
                    category: o.category.clone(),
                    height_m: o.height_m,
                    height_px: o.height_px,
                    distance_m: o.distance_m,
                    source: o.source.clone(),
                };
                (o.variant.clone(), json)
            })
            .collect::<Vec<_>>();
        PersonJson {
            bbox: p.r#box,
            score: p.score,
            relevant: p.relevant,
            reason: p.reason.clone(),
            ground: p.ground,
            path_distance: p.path_distance,
            ground_source: p.ground_source.clone(),
            placement: p.placement.clone(),
            lidar_distance: p.lidar_distance,
            camera_distance: p.camera_distance,
            disagreement: p.disagreement,
            feet_visible: p.feet_visible,
            contact_px: p.contact_px,
            contact_source: p.contact_source.clone(),
            judged,
            objects: Ordered(objects),
        }
    }
}

fn parse<T: for<'de> Deserialize<'de>>(json: &str, field: &'static str, frame: &str) -> SchemaResult<T> {
    // A record with no list at all (an error result's) has no people.
    let json = if json.is_empty() { "[]" } else { json };
    serde_json::from_str(json).map_err(|e| SchemaError::BadJson { frame: frame.to_owned(), field, why: e.to_string() })
}

fn to_json<T: Serialize>(value: &T) -> String {
    serde_json::to_string(value).unwrap_or_else(|e| unreachable!("plain records serialize: {e}"))
}

impl FramePeople {
    /// A stored message of the given layout; an error naming the frame when its people do not
    /// parse, never zero people.
    pub fn decode_layout(data: &[u8], layout: PeopleLayout) -> SchemaResult<Self> {
        if layout == PeopleLayout::Typed {
            return Self::decode(data);
        }
        let j = FramePeopleJson::decode(data)?;
        let frame = format!("{} #{}", j.bag, j.frame_index);
        let people: Vec<PersonJson> = parse(&j.people_json, "people_json", &frame)?;
        let dropped: Vec<DroppedJson> = parse(&j.dropped_json, "dropped_json", &frame)?;
        Ok(FramePeople {
            bag: j.bag,
            frame_index: j.frame_index,
            stamp_ns: j.stamp_ns,
            status: j.status,
            reason: j.reason,
            people: people.into_iter().map(Into::into).collect(),
            pairs_made: j.pairs_made,
            pairs_verified: j.pairs_verified,
            dropped: dropped.into_iter().map(|d| DroppedPair { pair_id: d.pair_id, variant: d.variant, reason: d.reason }).collect(),
            worker_id: j.worker_id,
            attempts: j.attempts,
        })
    }

    /// The message in the given layout.
    pub fn encode_layout(&self, layout: PeopleLayout) -> Vec<u8> {
        if layout == PeopleLayout::Typed {
            return self.encode();
        }
        let people: Vec<PersonJson> = self.people.iter().map(Into::into).collect();
        let dropped: Vec<DroppedJson> =
            self.dropped.iter().map(|d| DroppedJson { pair_id: d.pair_id.clone(), variant: d.variant.clone(), reason: d.reason.clone() }).collect();
        FramePeopleJson {
            bag: self.bag.clone(),
            frame_index: self.frame_index,
            stamp_ns: self.stamp_ns,
            status: self.status,
            reason: self.reason.clone(),
            people_json: to_json(&people),
            pairs_made: self.pairs_made,
            pairs_verified: self.pairs_verified,
            dropped_json: to_json(&dropped),
            worker_id: self.worker_id.clone(),
            attempts: self.attempts,
        }
        .encode()
    }
}

/// The schema of the layout, as written into a file of that format.
pub fn people_schema(layout: PeopleLayout) -> String {
    use crate::record::Message;
    match layout {
        PeopleLayout::Typed => FramePeople::schema(),
        PeopleLayout::Json => FramePeopleJson::schema(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_2x_record_reads_typed_and_a_broken_one_is_a_located_error() {
        // As relevance.Decision.to_json wrote it in format 2.1, with a judged variant.
        let json = r#"[{"box": [10.0, 20.0, 30.5, 80.0], "score": 0.91, "relevant": true, "reason": null,
            "ground": [4.2, -0.3], "path_distance": 0.12, "ground_source": "lidar", "lidar_distance": 4.21,
            "camera_distance": 4.4, "feet_visible": true, "contact_px": [20.0, 79.0], "contact_source": "landmarks",
            "judged": {"object/0": {"ssdlite": {"role": "detector", "person": false, "score": 0.1},
                                    "hog": {"role": "judge", "person": false, "score": 0.0}}},
            "objects": {"object/0": {"category": "traffic_cone", "height_m": 0.7, "height_px": 55.1, "distance_m": 4.3, "source": "renderer"},
                        "object/3": {"category": "fire_hydrant", "height_m": 0.6}},
            "disagreement": 0.19},
            {"box": [1, 2, 3, 4], "score": 0.5, "relevant": false, "reason": "area_small", "ground": null,
            "path_distance": null, "ground_source": null, "lidar_distance": null, "camera_distance": null,
            "feet_visible": null, "contact_px": null, "contact_source": null, "disagreement": null}]"#;
        let old = FramePeopleJson {
            bag: "a.bag".into(),
            frame_index: 7,
            people_json: json.into(),
            dropped_json: r#"[{"variant": "object/1", "reason": "bystander_changed"}]"#.into(),
            ..Default::default()
        };
        let f = FramePeople::decode_layout(&old.encode(), PeopleLayout::Json).unwrap();
        assert_eq!(f.people.len(), 2);
        let p = &f.people[0];
        assert_eq!((p.r#box, p.ground, p.ground_source.as_deref()), ([10.0, 20.0, 30.5, 80.0], Some([4.2, -0.3]), Some("lidar")));
        // The maps become lists in the order of the text (the order the workers gave them).
        assert_eq!(
            p.judged.iter().map(|v| (v.variant.as_str(), v.judge.as_str(), v.person)).collect::<Vec<_>>(),
            [("object/0", "ssdlite", false), ("object/0", "hog", false)]
        );
        assert_eq!((p.objects[0].variant.as_str(), p.objects[0].height_px), ("object/0", 55.1));
        assert!(p.objects[1].distance_m.is_nan() && p.objects[1].source.is_empty());
        assert_eq!((f.people[1].relevant, f.people[1].reason.as_deref(), f.people[1].ground), (false, Some("area_small"), None));
        assert_eq!((f.dropped[0].variant.as_str(), f.dropped[0].reason.as_str()), ("object/1", "bystander_changed"));
        // Written back in the old layout it reads the same (compared without the object of
        // unknown measures: NaN is not equal to itself); the typed layout is another message.
        let mut known = f.clone();
        known.people[0].objects.truncate(1);
        let again = known.encode_layout(PeopleLayout::Json);
        assert_eq!(FramePeople::decode_layout(&again, PeopleLayout::Json).unwrap(), known);
        assert_eq!(FramePeople::decode(&known.encode()).unwrap(), known);
        assert!(FramePeople::decode(&again).is_err());
        let broken = FramePeopleJson { people_json: r#"[{"box": [1, 2]}]"#.into(), ..old };
        let err = FramePeople::decode_layout(&broken.encode(), PeopleLayout::Json).unwrap_err().to_string();
        assert!(err.contains("a.bag #7") && err.contains("people_json"), "{err}");
    }

    #[test]
    fn the_layout_follows_the_major_version() {
        for (v, layout) in
            [(Some("1.1"), PeopleLayout::Json), (Some("2.1"), PeopleLayout::Json), (Some("3.0"), PeopleLayout::Typed), (None, PeopleLayout::Typed)]
        {
            assert_eq!(PeopleLayout::of_version(v), layout, "{v:?}");
        }
    }

    #[test]
    fn the_spec_s_people_table_names_every_field() {
        let spec = include_str!("../SPEC.md");
        let table = spec.split_once("### People records").unwrap().1.split_once("###").unwrap().0;
        for key in crate::work::Person::FIELDS {
            assert!(table.contains(&format!("`{key}`")), "SPEC.md's people table lacks {key}");
        }
    }
}
