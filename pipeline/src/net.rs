//! Zenoh session settings shared by every verb that opens one (build, router).

use std::path::Path;

/// A zenoh configuration: `file` (JSON5, for TLS, authentication, access control) if given,
/// then the mode and the endpoints on top, and multicast and gossip scouting off: sessions
/// reach exactly the endpoints they are given (SPEC.md, "Work protocol").
pub fn zenoh_config(mode: &str, listen: &[String], connect: &[String], file: Option<&Path>) -> anyhow::Result<zenoh::Config> {
    let mut c = match file {
        Some(p) => zenoh::Config::from_file(p).map_err(|e| anyhow::anyhow!("zenoh config file {}: {e}", p.display()))?,
        None => zenoh::Config::default(),
    };
    if !matches!(mode, "peer" | "client" | "router") {
        anyhow::bail!("zenoh mode {mode:?}: expected peer, client or router");
    }
    let set = |c: &mut zenoh::Config, k: &str, v: String| c.insert_json5(k, &v).map_err(|e| anyhow::anyhow!("zenoh config {k} = {v}: {e}"));
    set(&mut c, "mode", serde_json::to_string(mode)?)?;
    for (key, value) in dataset_schema::definitions::ZENOH_SESSION_SETTINGS {
        set(&mut c, key, value.into())?;
    }
    if !listen.is_empty() {
        set(&mut c, "listen/endpoints", serde_json::to_string(listen)?)?;
    }
    if !connect.is_empty() {
        set(&mut c, "connect/endpoints", serde_json::to_string(connect)?)?;
    }
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scouting_is_off_and_endpoints_are_the_given_ones() {
        let c = zenoh_config("peer", &["tcp/127.0.0.1:7450".into()], &[], None).unwrap();
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(c.get_json("scouting/gossip/enabled").unwrap(), "false");
        assert_eq!(c.get_json("listen/endpoints").unwrap(), r#"["tcp/127.0.0.1:7450"]"#);
        assert!(zenoh_config("mesh", &[], &[], None).is_err());
    }
}
