//! The one reader of run configs written by older uav-marl versions: keys added after runs
//! were first written take, in a run that lacks them, the value the run behaved by (tested in
//! `tests/config.rs`: an old MA-SAC and an old VDN run's `config.toml` load as they ran).

/// Keys added after runs were first written whose default changes what an algorithm does:
/// section, key, and the value (TOML) that a run written before the key existed behaved by.
pub const LEGACY_VALUES: &[(&str, &str, &str)] = &[
    ("coma", "target_update_interval", "0"),
    ("coma", "mask_inactive", "false"),
    ("vdn", "batch_size", "0"),
    ("vdn", "updates_per_step", "0"),
    ("vdn", "buffer_capacity", "0"),
    ("qmix", "lr", "0"),
];

/// Fills into the parsed run config `doc` every key of [`LEGACY_VALUES`] that its section
/// lacks, with a note on stderr naming `origin`.
pub(super) fn fill_legacy_values(doc: &mut toml::Table, origin: &str) {
    for &(section, key, value) in LEGACY_VALUES {
        let Some(table) = doc.get_mut(section).and_then(toml::Value::as_table_mut) else { continue };
        if !table.contains_key(key) {
            eprintln!(
                "note: {origin} predates {section}.{key}; the run keeps its former behaviour ({section}.{key} = {value})"
            );
            let parsed: toml::Table = toml::from_str(&format!("v = {value}")).expect("a literal TOML value");
            table.insert(key.to_string(), parsed["v"].clone());
        }
    }
}
