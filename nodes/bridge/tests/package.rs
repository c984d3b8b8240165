//! The emitted ROS 2 interface package: every `.msg` of msgs/msg, a well-formed package.xml of
//! an interface package, a CMakeLists.txt that generates every message, and `.msg` files that
//! rosidl accepts (field and constant names, types of the package).

use std::collections::BTreeSet;
use std::path::Path;

fn msg_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../msgs/msg")
}

#[test]
fn the_package_lists_every_msg_and_is_well_formed() {
    let out = std::env::temp_dir().join(format!("dem_msgs_pkg_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_dem-bridge"))
        .arg("emit-msgs")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let root = out.join("dem_msgs");

    // every .msg of msgs/msg, byte for byte, and nothing else
    let sources: BTreeSet<String> = std::fs::read_dir(msg_dir())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.ends_with(".msg"))
        .collect();
    let emitted: BTreeSet<String> = std::fs::read_dir(root.join("msg"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(sources, emitted);
    assert!(sources.len() >= 15, "{sources:?}");
    for name in &sources {
        assert_eq!(
            std::fs::read(msg_dir().join(name)).unwrap(),
            std::fs::read(root.join("msg").join(name)).unwrap(),
            "{name}"
        );
    }

    // package.xml: well-formed, format 3, an interface package
    let xml = std::fs::read_to_string(root.join("package.xml")).unwrap();
    let doc = roxmltree::Document::parse(&xml).expect("package.xml is well-formed XML");
    let pkg = doc.root_element();
    assert_eq!(pkg.tag_name().name(), "package");
    assert_eq!(pkg.attribute("format"), Some("3"));
    let text_of = |tag: &str| -> Vec<String> {
        pkg.children()
            .filter(|n| n.has_tag_name(tag))
            .map(|n| n.text().unwrap_or_default().trim().to_string())
            .collect()
    };
    assert_eq!(text_of("name"), ["dem_msgs"]);
    for required in ["version", "description", "maintainer", "license"] {
        assert_eq!(text_of(required).len(), 1, "{required}");
    }
    assert!(
        pkg.children()
            .find(|n| n.has_tag_name("maintainer"))
            .unwrap()
            .attribute("email")
            .is_some()
    );
    let buildtool = text_of("buildtool_depend");
    assert!(buildtool.contains(&"ament_cmake".to_string()));
    assert!(buildtool.contains(&"rosidl_default_generators".to_string()));
    assert_eq!(text_of("exec_depend"), ["rosidl_default_runtime"]);
    assert_eq!(text_of("member_of_group"), ["rosidl_interface_packages"]);
    let build_type = pkg
        .descendants()
        .find(|n| n.has_tag_name("build_type"))
        .and_then(|n| n.text());
    assert_eq!(build_type, Some("ament_cmake"));

    // CMakeLists.txt: every message through rosidl_generate_interfaces
    let cmake = std::fs::read_to_string(root.join("CMakeLists.txt")).unwrap();
    assert!(cmake.contains("project(dem_msgs)"));
    assert!(cmake.contains("find_package(rosidl_default_generators REQUIRED)"));
    let start = cmake
        .find("rosidl_generate_interfaces(${PROJECT_NAME}")
        .unwrap();
    let block = &cmake[start..start + cmake[start..].find(')').unwrap()];
    let listed: BTreeSet<String> = block
        .split('"')
        .filter(|s| s.starts_with("msg/"))
        .map(|s| s.trim_start_matches("msg/").to_string())
        .collect();
    assert_eq!(listed, sources);
    assert!(cmake.trim_end().ends_with("ament_package()"));
    let _ = std::fs::remove_dir_all(&out);
}

/// What rosidl_adapter accepts: field names `[a-z][a-z0-9_]*` without `__` or a trailing `_`,
/// constant names upper case, primitive types or `dem_msgs/` types of the package.
#[test]
fn every_msg_is_valid_rosidl() {
    let primitives = [
        "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
        "uint32", "int64", "uint64", "string", "wstring",
    ];
    let types: BTreeSet<String> = dem_msgs::DEFINITIONS
        .iter()
        .map(|(n, _)| n.rsplit('/').next().unwrap().to_string())
        .collect();
    let field_ok = |s: &str| {
        s.chars().next().is_some_and(|c| c.is_ascii_lowercase())
            && s.chars()
                .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
            && !s.contains("__")
            && !s.ends_with('_')
    };
    for (name, text) in dem_msgs::DEFINITIONS {
        for (k, line) in text.lines().enumerate() {
            let line = line.split('#').next().unwrap().trim();
            if line.is_empty() {
                continue;
            }
            let mut parts = line.splitn(2, char::is_whitespace);
            let ty = parts.next().unwrap();
            let rest = parts.next().unwrap_or_default().trim();
            let at = format!("{name}:{}: `{line}`", k + 1);
            let base = ty.split('[').next().unwrap();
            if let Some(pkg_ty) = base.strip_prefix("dem_msgs/") {
                assert!(types.contains(pkg_ty), "{at}: unknown type");
            } else {
                assert!(primitives.contains(&base), "{at}: unknown type");
            }
            if let Some((cname, value)) = rest.split_once('=') {
                let cname = cname.trim();
                assert!(
                    cname
                        .chars()
                        .all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || c == '_'),
                    "{at}: constant name"
                );
                assert!(!value.trim().is_empty(), "{at}: constant value");
            } else {
                let fname = rest.split_whitespace().next().unwrap_or_default();
                assert!(field_ok(fname), "{at}: field name");
            }
        }
    }
}
