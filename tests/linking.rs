//! What the binaries link. `rig`, the supervisor that runs at real-time
//! priority on the rig PC, links no plotting, font or image code: the
//! figures are `rig-plot`'s, a binary of its own. And no binary links a
//! system library beyond the C runtime's, so that building needs no `-dev`
//! package (plotters' `ttf` feature once made every build need fontconfig
//! and freetype).

use std::collections::BTreeSet;
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::Command;

use rig_testkit::{profile_dir, workspace_root};

/// The crates that draw: plotters and its backends, the font stacks
/// (`ab_glyph`, which rig-plot uses, and `ttf`'s font-kit with the
/// fontconfig and freetype bindings), the image encoders.
const DRAWING_CRATES: &[&str] = &[
    "plotters",
    "plotters-backend",
    "plotters-bitmap",
    "plotters-svg",
    "ab_glyph",
    "ab_glyph_rasterizer",
    "owned_ttf_parser",
    "ttf-parser",
    "font-kit",
    "yeslogic-fontconfig-sys",
    "freetype-sys",
    "image",
    "png",
    "jpeg-decoder",
    "gif",
];

/// The crates `package` depends on to build its normal targets (no dev or
/// build dependencies), by name.
fn normal_dependencies(package: &str) -> BTreeSet<String> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let output = Command::new(cargo)
        .args(["tree", "-p", package, "-e", "normal", "--prefix", "none"])
        .current_dir(workspace_root())
        .output()
        .expect("cargo tree runs");
    assert!(
        output.status.success(),
        "cargo tree -p {package}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8_lossy(&output.stdout)
        .lines()
        .filter_map(|line| line.split_whitespace().next())
        .map(str::to_owned)
        .collect()
}

#[test]
fn rig_depends_on_no_plotting_font_or_image_crate() {
    let rig = normal_dependencies("rigstack");
    for ours in ["rig-supervisor", "rig-campaign", "rig-replay"] {
        assert!(rig.contains(ours), "rig's tree lacks {ours}: {rig:?}");
    }
    let drawing: Vec<&str> = DRAWING_CRATES
        .iter()
        .copied()
        .filter(|c| rig.contains(*c))
        .collect();
    assert!(
        drawing.is_empty(),
        "rig links {drawing:?}; figures are drawn by rig-plot (`cargo tree -p rigstack -e normal \
         -i CRATE` shows what pulls one in)"
    );
    // The names are the ones drawing pulls in: rig-plot has them.
    let plot = normal_dependencies("rig-plot");
    for used in ["plotters", "ab_glyph", "png"] {
        assert!(
            plot.contains(used),
            "rig-plot's tree lacks {used}: {plot:?}"
        );
    }
}

/// The shared libraries the C runtime is made of: what a Rust binary links
/// on Linux without any `-sys` crate linking a system library.
const C_RUNTIME: &[&str] = &[
    "linux-vdso.so",
    "ld-linux",
    "libc.so",
    "libm.so",
    "libgcc_s.so",
    "libpthread.so",
    "libdl.so",
    "librt.so",
    "libutil.so",
];

/// The shared libraries `binary` needs, as `ldd` names them (none for a
/// static one).
fn shared_libraries(binary: &Path) -> Vec<String> {
    let output = Command::new("ldd")
        .arg(binary)
        .output()
        .expect("ldd runs (glibc's libc-bin)");
    let stdout = String::from_utf8_lossy(&output.stdout);
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(
            format!("{stdout}{stderr}").contains("not a dynamic executable"),
            "ldd {}: {stdout}{stderr}",
            binary.display()
        );
        return Vec::new();
    }
    stdout
        .lines()
        .filter_map(|line| line.split_whitespace().next())
        .map(str::to_owned)
        .collect()
}

#[test]
fn no_built_binary_links_fontconfig_freetype_or_any_library_beyond_the_c_runtime() {
    // Builds every binary of the workspace into the profile directory.
    rig_testkit::binary("rig");
    let mut checked = BTreeSet::new();
    let mut offending = Vec::new();
    let dir = profile_dir();
    for entry in std::fs::read_dir(&dir).expect("the profile directory") {
        let path = entry.expect("an entry").path();
        let executable = std::fs::metadata(&path)
            .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0);
        if !executable || path.extension().is_some() {
            continue;
        }
        for library in shared_libraries(&path) {
            let name = library.rsplit('/').next().unwrap_or(&library);
            if !C_RUNTIME.iter().any(|c| name.starts_with(c)) {
                offending.push(format!("{} links {library}", path.display()));
            }
        }
        if let Some(name) = path.file_name() {
            checked.insert(name.to_string_lossy().into_owned());
        }
    }
    for binary in ["rig", "rig-plot", "rig-sim", "rig-stability", "rig-plant"] {
        assert!(
            checked.contains(binary),
            "{binary} not among the binaries in {}: {checked:?}",
            dir.display()
        );
    }
    assert!(offending.is_empty(), "{}", offending.join("\n"));
}
