//! The forms of the names that become paths or keys: pair ids, bag names, frame indexes
//! (SPEC.md, "Names"). Whatever reads them from outside (a zenoh reply, a dataset file, a
//! worker's result) checks them here before they name a file.

use blake2::digest::{Update, VariableOutput};
use blake2::Blake2bVar;

use crate::{SchemaError, SchemaResult};

/// Hex digits of a pair id: blake2b with a 10-byte digest (SPEC.md, "Pairs").
pub const PAIR_ID_HEX_LEN: usize = 20;

/// Longest bag name: what one path component may hold on the file systems salsa runs on.
pub const MAX_BAG_NAME_BYTES: usize = 255;

fn bad(what: &'static str, value: &str, expected: &'static str) -> SchemaError {
    SchemaError::BadName { what, value: value.to_owned(), expected }
}

/// A pair id is exactly `PAIR_ID_HEX_LEN` lowercase hexadecimal digits.
pub fn check_pair_id(id: &str) -> SchemaResult<&str> {
    let ok = id.len() == PAIR_ID_HEX_LEN && id.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b));
    if ok {
        Ok(id)
    } else {
        Err(bad("pair id", id, "20 lowercase hexadecimal digits"))
    }
}

/// A bag name is one path component: not empty, not `.` or `..`, no `/`, `\` or NUL, no
/// leading `-` (it would read as an option), at most `MAX_BAG_NAME_BYTES` bytes.
pub fn check_bag_name(name: &str) -> SchemaResult<&str> {
    let expected = "one path component: not empty, not . or .., no / \\ or NUL, no leading -, at most 255 bytes";
    let ok = !name.is_empty() && name != "." && name != ".." && !name.starts_with('-') && name.len() <= MAX_BAG_NAME_BYTES && !name.contains(['/', '\\', '\0']);
    if ok {
        Ok(name)
    } else {
        Err(bad("bag name", name, expected))
    }
}

/// A frame index as it appears in a key: decimal digits of a `uint32`, no sign, no spaces.
pub fn parse_frame_index(text: &str) -> SchemaResult<u32> {
    let digits = !text.is_empty() && text.bytes().all(|b| b.is_ascii_digit());
    digits.then(|| text.parse::<u32>().ok()).flatten().ok_or_else(|| bad("frame index", text, "a decimal uint32"))
}

/// Separates the fields that are hashed into seeds and ids: ASCII unit separator.
const FIELD_SEPARATOR: &str = "\u{1f}";

fn blake2b(bytes: &[u8], digest_len: usize) -> Vec<u8> {
    let mut h = Blake2bVar::new(digest_len).expect("a blake2b digest length between 1 and 64");
    h.update(bytes);
    let mut out = vec![0u8; digest_len];
    h.finalize_variable(&mut out).expect("the length asked for");
    out
}

/// The seed of one variant's randomness (SPEC.md, "Pairs"): BLAKE2b-64 of
/// `dataset_seed␟bag␟frame_index␟variant`, read little-endian, top bit cleared.
pub fn derive_seed(dataset_seed: u64, bag: &str, frame_index: u32, variant: &str) -> u64 {
    let text = [dataset_seed.to_string(), bag.to_owned(), frame_index.to_string(), variant.to_owned()].join(FIELD_SEPARATOR);
    let d = blake2b(text.as_bytes(), 8);
    u64::from_le_bytes(d.try_into().expect("8 bytes")) & 0x7FFF_FFFF_FFFF_FFFF
}

/// The backends a result names (`backends_json`: {stage: {name, version, ...}}), as the
/// `stage=name@version` parts of a pair id, in stage order.
pub fn backend_parts(backends_json: &str) -> SchemaResult<Vec<String>> {
    let bad = |why: &str| SchemaError::BadValue {
        context: "backends_json",
        field: "backends_json",
        value: backends_json.chars().take(80).collect(),
        expected: if why.is_empty() { "a JSON object" } else { "{stage: {name, version}}" },
    };
    let v: serde_json::Value = serde_json::from_str(backends_json).map_err(|_| bad(""))?;
    let map = v.as_object().ok_or_else(|| bad(""))?;
    let mut parts = Vec::with_capacity(map.len());
    for (stage, b) in map {
        let field = |k: &str| b.get(k).and_then(|x| x.as_str()).ok_or_else(|| bad("x"));
        parts.push((stage.clone(), format!("{stage}={}@{}", field("name")?, field("version")?)));
    }
    // Stage order, whatever order the map keeps its keys in.
    parts.sort();
    Ok(parts.into_iter().map(|(_, p)| p).collect())
}

/// A pair's id (SPEC.md, "Pairs"): BLAKE2b-80, as lowercase hex, of
/// `bag␟frame_index␟stamp_ns␟variant␟dataset_seed` followed by `␟stage=name@version` for each
/// backend in stage order.
pub fn pair_id(bag: &str, frame_index: u32, stamp_ns: i64, variant: &str, dataset_seed: u64, backend_parts: &[String]) -> String {
    let mut fields = vec![bag.to_owned(), frame_index.to_string(), stamp_ns.to_string(), variant.to_owned(), dataset_seed.to_string()];
    fields.extend(backend_parts.iter().cloned());
    blake2b(fields.join(FIELD_SEPARATOR).as_bytes(), PAIR_ID_HEX_LEN / 2).iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_ids_are_twenty_lowercase_hex_digits() {
        assert!(check_pair_id("8c5898d9808ddaba281a").is_ok());
        for bad in ["", "8C5898D9808DDABA281A", "8c5898d9808ddaba281", "8c5898d9808ddaba281aa", "../../../../PPPPPPPP", "/etc/passwd", "8c5898d9808ddaba281g"] {
            let e = check_pair_id(bad).unwrap_err();
            assert!(e.to_string().contains("is not a pair id"), "{e}");
        }
    }

    #[test]
    fn bag_names_are_one_path_component() {
        for good in ["a.bag", "A_Spot_Library_Fountain_Tue_Nov_9_35.bag", "..x.bag", "x..bag"] {
            assert!(check_bag_name(good).is_ok(), "{good}");
        }
        let long = "b".repeat(256);
        for bad in ["", ".", "..", "../../x", "/abs.bag", "a/b.bag", "a\\b.bag", "a\0.bag", "-rf.bag", long.as_str()] {
            assert!(check_bag_name(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn ids_and_seeds_are_the_specs_blake2b() {
        // Python's hashlib.blake2b (an implementation that is not this one) gives these:
        // blake2b("0\x1fa.bag\x1f3\x1fobject-0".encode(), digest_size=8) and
        // blake2b("a.bag\x1f3\x1f100\x1fobject-0\x1f0\x1fdetector=d@1".encode(), digest_size=10).
        let parts = backend_parts(r#"{"detector": {"name": "d", "version": "1", "weights": null}}"#).unwrap();
        assert_eq!(parts, vec!["detector=d@1".to_owned()]);
        let id = pair_id("a.bag", 3, 100, "object-0", 0, &parts);
        assert_eq!(id, "4bbba8b29109297e0730");
        assert_eq!(derive_seed(0, "a.bag", 3, "object-0"), 1_234_908_356_043_092_249);
        assert_ne!(id, pair_id("a.bag", 3, 100, "object-1", 0, &parts));
        assert_ne!(derive_seed(0, "a.bag", 3, "object-0"), derive_seed(1, "a.bag", 3, "object-0"));
        assert!(derive_seed(u64::MAX, "a.bag", 3, "x") < 1 << 63);
        assert!(backend_parts("[]").is_err() && backend_parts(r#"{"detector": {"name": "d"}}"#).is_err());
    }

    #[test]
    fn frame_indexes_are_plain_decimal_uint32() {
        assert_eq!(parse_frame_index("0").unwrap(), 0);
        assert_eq!(parse_frame_index("4294967295").unwrap(), u32::MAX);
        for bad in ["", "-1", "+1", " 1", "1 ", "0x10", "4294967296", "1e3"] {
            assert!(parse_frame_index(bad).is_err(), "{bad:?}");
        }
    }
}
