//! Where the desktop app and `relight analyze` find environment maps: the folder named by
//! `RELIGHT_ENVMAPS`, else the `assets/envmaps` folder of the repository the executable was
//! built in (the first one above the executable). With none, callers use the built-in sky.

use std::path::{Path, PathBuf};

/// The variable that names a folder of `.exr` / `.hdr` maps.
pub(crate) const VAR: &str = "RELIGHT_ENVMAPS";

/// The `.exr` / `.hdr` files of the env-map folder, sorted by name; when there are none,
/// a line on stderr says why and that the built-in sky is used instead.
pub(crate) fn or_sky() -> Vec<PathBuf> {
    match find() {
        Ok(maps) => maps,
        Err(why) => {
            eprintln!("{why}: using the built-in sky (set {VAR} to a folder of .exr/.hdr maps)");
            Vec::new()
        }
    }
}

/// The maps of `$RELIGHT_ENVMAPS`, or of the repository's `assets/envmaps`; an error saying
/// which folder was looked at when it holds none.
fn find() -> Result<Vec<PathBuf>, String> {
    let dir = match std::env::var_os(VAR) {
        Some(d) => PathBuf::from(d),
        None => {
            let exe = std::env::current_exe().map_err(|e| format!("no executable path: {e}"))?;
            let exe = exe.canonicalize().unwrap_or(exe);
            folder_above(&exe).ok_or_else(|| {
                format!(
                    "no assets/envmaps folder above {} and no {VAR}",
                    exe.display()
                )
            })?
        }
    };
    maps_in(&dir)
}

/// The first `assets/envmaps` folder in the ancestors of `path`.
fn folder_above(path: &Path) -> Option<PathBuf> {
    path.ancestors()
        .skip(1)
        .map(|d| d.join("assets").join("envmaps"))
        .find(|d| d.is_dir())
}

/// The `.exr` / `.hdr` files of `dir`, sorted; an error naming `dir` when it holds none.
fn maps_in(dir: &Path) -> Result<Vec<PathBuf>, String> {
    let entries =
        std::fs::read_dir(dir).map_err(|e| format!("cannot read {}: {e}", dir.display()))?;
    let mut maps: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| is_envmap(p))
        .collect();
    if maps.is_empty() {
        return Err(format!("no .exr or .hdr file in {}", dir.display()));
    }
    maps.sort();
    Ok(maps)
}

fn is_envmap(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("exr") || e.eq_ignore_ascii_case("hdr"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_repository_maps_are_found_from_inside_it() {
        let here = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
        let dir = folder_above(&here.join("envmaps.rs")).expect("assets/envmaps above src/");
        let shipped = here.join("../../../assets/envmaps").canonicalize().unwrap();
        assert_eq!(dir.canonicalize().unwrap(), shipped);
        let maps = maps_in(&dir).expect("the shipped maps");
        assert!(
            maps.iter().any(|p| p.ends_with("potsdamer_platz_1k.hdr")),
            "{maps:?}"
        );
        assert!(maps.windows(2).all(|w| w[0] < w[1]), "sorted: {maps:?}");
    }

    #[test]
    fn a_folder_without_maps_is_an_error_naming_it() {
        let dir = std::env::temp_dir().join(format!("relight-envmaps-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("LICENSES.md"), "not a map").unwrap();
        let err = maps_in(&dir).unwrap_err();
        assert!(err.contains(&dir.display().to_string()), "{err}");
        assert!(
            maps_in(&dir.join("missing"))
                .unwrap_err()
                .contains("cannot read")
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn only_exr_and_hdr_files_count() {
        assert!(is_envmap(Path::new("a/b.EXR")));
        assert!(is_envmap(Path::new("b.hdr")));
        assert!(!is_envmap(Path::new("LICENSES.md")));
        assert!(!is_envmap(Path::new("hdr")));
    }
}
