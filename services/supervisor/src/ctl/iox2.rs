//! The iceoryx2 config file of a running set, for iceoryx2's own tools
//! (`iox2`, iceoryx2-cli 0.10) and other clients (the Python package
//! `rigstack`): they find a set by its prefix and root.
//!
//! `iox2` takes neither from its command line or environment: it reads
//! `./config/iceoryx2.toml` relative to its working directory, then
//! `~/.config/iceoryx2/iceoryx2.toml`, then `/etc/iceoryx2/iceoryx2.toml`
//! (and otherwise uses prefix `iox2_` and root `/tmp/iceoryx2/`, where it
//! sees nothing of ours). So a run writes the file as
//! [`CONFIG_PATH`] in its directory, where `cd DIR && iox2 service list`
//! finds it, and `rig ctl iox2-config` prints the same text.
//!
//! Only the prefix and root differ from iceoryx2's defaults in the set
//! (`rig_node::ipc::IpcSettings::config`), so the file names only those;
//! iceoryx2 fills in the rest.

use std::path::{Path, PathBuf};

use rig_node::ipc::IpcSettings;

/// Where a run or session writes its config, relative to its directory:
/// where `iox2` started in that directory looks.
pub const CONFIG_PATH: &str = "config/iceoryx2.toml";

/// The config file's text for the set on `ipc`.
pub fn config_text(ipc: &IpcSettings) -> String {
    // The set's nodes get the root with a trailing slash
    // (`IpcSettings::config`); so do the tools.
    let root = if ipc.root.ends_with('/') {
        ipc.root.clone()
    } else {
        format!("{}/", ipc.root)
    };
    format!(
        "# The iceoryx2 prefix and root of the rigstack set on prefix {prefix}, for\n\
         # iceoryx2's tools: `iox2` started in the directory above config/ reads it\n\
         # (it has no option for it), the Python package takes it as\n\
         # rigstack.subscribe(..., config=PATH). Written by rig; `rig ctl iox2-config`\n\
         # prints it.\n\
         [global]\n\
         root-path = {root}\n\
         prefix = {prefix_value}\n",
        prefix = ipc.prefix,
        root = toml_string(&root),
        prefix_value = toml_string(&ipc.prefix),
    )
}

/// Writes [`config_text`] to `dir`/[`CONFIG_PATH`]; returns the file's path.
pub fn write_config(dir: &Path, ipc: &IpcSettings) -> std::io::Result<PathBuf> {
    let path = dir.join(CONFIG_PATH);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)?;
    }
    std::fs::write(&path, config_text(ipc))?;
    Ok(path)
}

/// `text` as a TOML basic string, quoted and escaped.
fn toml_string(text: &str) -> String {
    toml::Value::String(text.to_owned()).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_config_names_the_sets_prefix_and_root_under_global() {
        let ipc = IpcSettings {
            prefix: "lab_2.rig-a_".to_owned(),
            root: "/tmp/rig a".to_owned(),
        };
        let text = config_text(&ipc);
        let parsed: toml::Table = toml::from_str(&text).expect("the config is TOML");
        let global = parsed["global"].as_table().expect("[global]");
        assert_eq!(global["prefix"].as_str(), Some("lab_2.rig-a_"));
        assert_eq!(global["root-path"].as_str(), Some("/tmp/rig a/"));
        assert_eq!(parsed.len(), 1, "{text}");
        assert_eq!(global.len(), 2, "{text}");
    }

    #[test]
    fn a_root_with_a_quote_stays_one_toml_string() {
        let ipc = IpcSettings {
            prefix: "p_".to_owned(),
            root: "/tmp/a\"b\\c/".to_owned(),
        };
        let parsed: toml::Table = toml::from_str(&config_text(&ipc)).expect("TOML");
        assert_eq!(
            parsed["global"]["root-path"].as_str(),
            Some("/tmp/a\"b\\c/")
        );
    }

    #[test]
    fn the_file_goes_where_iox2_looks_from_the_runs_directory() {
        let dir = tempfile::tempdir().expect("tempdir");
        let ipc = IpcSettings::default();
        let path = write_config(dir.path(), &ipc).expect("written");
        assert_eq!(path, dir.path().join("config").join("iceoryx2.toml"));
        assert_eq!(
            std::fs::read_to_string(&path).expect("read"),
            config_text(&ipc)
        );
    }
}
