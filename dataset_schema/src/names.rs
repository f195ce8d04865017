//! The forms of the names that become paths or keys: pair ids, bag names, frame indexes
//! (SPEC.md, "Names"). Whatever reads them from outside (a zenoh reply, a dataset file, a
//! worker's result) checks them here before they name a file.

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
    fn frame_indexes_are_plain_decimal_uint32() {
        assert_eq!(parse_frame_index("0").unwrap(), 0);
        assert_eq!(parse_frame_index("4294967295").unwrap(), u32::MAX);
        for bad in ["", "-1", "+1", " 1", "1 ", "0x10", "4294967296", "1e3"] {
            assert!(parse_frame_index(bad).is_err(), "{bad:?}");
        }
    }
}
