//! A frame's people as the workers describe them (`FramePeople.people_json`, a JSON list of
//! the objects SPEC.md, "Pairs", lists) and the pairs they dropped (`dropped_json`), typed:
//! one reading of them for every verb, and a located error for one that does not parse
//! rather than zero people.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::{SchemaError, SchemaResult};

/// Where a person's ground point came from (SPEC.md, "Pairs": `ground_source`).
pub const GROUND_SOURCES: [&str; 2] = ["lidar", "camera"];

/// The keys of a person record (SPEC.md, "People records"), in its table's order.
pub const PERSON_KEYS: [&str; 16] = [
    "box",
    "score",
    "relevant",
    "reason",
    "ground",
    "path_distance",
    "ground_source",
    "placement",
    "lidar_distance",
    "camera_distance",
    "disagreement",
    "feet_visible",
    "contact_px",
    "contact_source",
    "judged",
    "objects",
];

/// One detection and what the relevance filter decided about it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Person {
    /// x0, y0, x1, y1 in pixels.
    #[serde(rename = "box")]
    pub bbox: [f64; 4],
    pub score: f64,
    pub relevant: bool,
    /// Why it is not relevant (a name of `relevance.py`); none when it is.
    #[serde(default)]
    pub reason: Option<String>,
    /// The ground contact in base_link, m; none when it could not be placed.
    #[serde(default)]
    pub ground: Option<[f64; 2]>,
    #[serde(default)]
    pub path_distance: Option<f64>,
    /// One of [`GROUND_SOURCES`]; none with no ground.
    #[serde(default)]
    pub ground_source: Option<String>,
    /// How sure the ground is: one of `definitions::PLACEMENTS`; none where no method placed
    /// the person (or in datasets from before it).
    #[serde(default)]
    pub placement: Option<String>,
    #[serde(default)]
    pub lidar_distance: Option<f64>,
    #[serde(default)]
    pub camera_distance: Option<f64>,
    #[serde(default)]
    pub disagreement: Option<f64>,
    #[serde(default)]
    pub feet_visible: Option<bool>,
    /// The feet's contact pixel (u, v).
    #[serde(default)]
    pub contact_px: Option<[f64; 2]>,
    #[serde(default)]
    pub contact_source: Option<String>,
    /// Per variant, per judge, its verdict on this person in the edited scene.
    #[serde(default)]
    pub judged: BTreeMap<String, BTreeMap<String, Verdict>>,
    /// Per variant, what was drawn in this person's place (SPEC.md, "Pairs": `objects`).
    #[serde(default)]
    pub objects: BTreeMap<String, serde_json::Value>,
}

/// One judge's verdict on one person of one edited scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    /// `detector` (the pipeline's own), `judge` (a model of another family), or `remains` (a
    /// second segmenter looking for leftover person pixels at an object pair's hole; its
    /// score is the share of the hole they make up).
    pub role: String,
    /// Whether it still saw a person there.
    pub person: bool,
    pub score: f64,
}

/// A pair that failed verification, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dropped {
    pub variant: String,
    pub reason: String,
}

fn parse<T: for<'de> Deserialize<'de>>(json: &str, field: &'static str, frame: &str) -> SchemaResult<T> {
    // A record with no list at all (an error result's) has no people.
    let json = if json.is_empty() { "[]" } else { json };
    serde_json::from_str(json).map_err(|e| SchemaError::BadJson { frame: frame.to_owned(), field, why: e.to_string() })
}

impl crate::pairs::FramePeople {
    /// "bag #index", for errors.
    fn place(&self) -> String {
        format!("{} #{}", self.bag, self.frame_index)
    }

    /// The frame's people, typed; an error naming the frame when the record does not parse.
    pub fn people(&self) -> SchemaResult<Vec<Person>> {
        parse(&self.people_json, "people_json", &self.place())
    }

    /// The pairs dropped in the frame, typed.
    pub fn dropped(&self) -> SchemaResult<Vec<Dropped>> {
        parse(&self.dropped_json, "dropped_json", &self.place())
    }
}

/// A work result's people (the same JSON), for the build's calibration pass.
pub fn parse_people(people_json: &str, frame: &str) -> SchemaResult<Vec<Person>> {
    parse(people_json, "people_json", frame)
}

#[cfg(test)]
mod tests {
    use super::{Person, PERSON_KEYS};
    use crate::pairs::FramePeople;

    #[test]
    fn the_keys_are_the_struct_s_and_the_spec_s() {
        let v = serde_json::to_value(Person::default()).unwrap();
        let mut keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        let mut expected = PERSON_KEYS.to_vec();
        keys.sort();
        expected.sort();
        assert_eq!(keys, expected);
        let spec = include_str!("../SPEC.md");
        let table = spec.split_once("### People records").unwrap().1.split_once("###").unwrap().0;
        for key in PERSON_KEYS {
            assert!(table.contains(&format!("`{key}`")), "SPEC.md's people table lacks {key}");
        }
    }

    #[test]
    fn a_worker_record_reads_typed_and_a_broken_one_is_a_located_error() {
        // As relevance.Decision.to_json writes it, with a judged variant.
        let json = r#"[{"box": [10.0, 20.0, 30.5, 80.0], "score": 0.91, "relevant": true, "reason": null,
            "ground": [4.2, -0.3], "path_distance": 0.12, "ground_source": "lidar", "lidar_distance": 4.21,
            "camera_distance": 4.4, "feet_visible": true, "contact_px": [20.0, 79.0], "contact_source": "pose",
            "judged": {"object/0": {"ssdlite": {"role": "detector", "person": false, "score": 0.1}}},
            "disagreement": 0.19},
            {"box": [1, 2, 3, 4], "score": 0.5, "relevant": false, "reason": "too_small", "ground": null,
            "path_distance": null, "ground_source": null, "lidar_distance": null, "camera_distance": null,
            "feet_visible": null, "contact_px": null, "contact_source": null, "disagreement": null}]"#;
        let f = FramePeople { bag: "a.bag".into(), frame_index: 7, people_json: json.into(), ..Default::default() };
        let people = f.people().unwrap();
        assert_eq!(people.len(), 2);
        assert_eq!(people[0].bbox, [10.0, 20.0, 30.5, 80.0]);
        assert_eq!(people[0].ground, Some([4.2, -0.3]));
        assert_eq!(people[0].ground_source.as_deref(), Some("lidar"));
        assert!(!people[0].judged["object/0"]["ssdlite"].person);
        assert_eq!((people[1].relevant, people[1].reason.as_deref(), people[1].ground), (false, Some("too_small"), None));
        assert_eq!(people[0].reason, None);
        assert!(f.dropped().unwrap().is_empty());
        let broken = FramePeople { people_json: r#"[{"box": [1, 2]}]"#.into(), ..f };
        let err = broken.people().unwrap_err().to_string();
        assert!(err.contains("a.bag #7") && err.contains("people_json"), "{err}");
    }
}
