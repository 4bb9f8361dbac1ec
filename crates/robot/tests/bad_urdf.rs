//! Malformed robot files give errors that name the file and the element, never a panic.

use std::path::Path;

use uprise_robot::{parse_urdf, LoadOptions};

const GOOD_LINK: &str =
    r#"<inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01"/></inertial>"#;

fn robot(body: &str) -> String {
    format!(
        r#"<?xml version="1.0"?>
<robot name="t">
  <link name="base">{GOOD_LINK}</link>
{body}
</robot>"#
    )
}

fn err(text: &str) -> String {
    let file = Path::new("robots/broken.urdf");
    let opts = LoadOptions {
        floating: true,
        ..Default::default()
    };
    match parse_urdf(text, file, &opts) {
        Ok(_) => panic!("accepted a bad file:\n{text}"),
        Err(e) => {
            let msg = e.to_string();
            assert!(
                msg.starts_with("robots/broken.urdf:"),
                "error does not name the file: {msg}"
            );
            msg
        }
    }
}

#[test]
fn missing_inertial_names_the_link() {
    let msg = err(&robot(
        r#"<link name="leg"/>
  <joint name="hip" type="revolute"><parent link="base"/><child link="leg"/><limit lower="-1" upper="1"/></joint>"#,
    ));
    assert!(
        msg.contains("link 'leg'") && msg.contains("inertial"),
        "{msg}"
    );
}

#[test]
fn unknown_joint_type_names_the_joint() {
    let msg = err(&robot(&format!(
        r#"<link name="leg">{GOOD_LINK}</link>
  <joint name="hip" type="wobbly"><parent link="base"/><child link="leg"/></joint>"#
    )));
    assert!(
        msg.contains("joint 'hip'") && msg.contains("wobbly"),
        "{msg}"
    );
}

#[test]
fn negative_mass_names_the_element() {
    let msg = err(&robot(
        r#"<link name="leg"><inertial><mass value="-2"/><inertia ixx="0.01" iyy="0.01" izz="0.01"/></inertial></link>
  <joint name="hip" type="continuous"><parent link="base"/><child link="leg"/></joint>"#,
    ));
    assert!(
        msg.contains("link 'leg' <inertial> <mass>") && msg.contains("negative mass"),
        "{msg}"
    );
}

#[test]
fn inertia_breaking_the_triangle_inequality_names_the_element() {
    // Positive definite, but 0.05 > 0.01 + 0.01: no rigid body has these moments.
    let msg = err(&robot(
        r#"<link name="leg"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.05"/></inertial></link>
  <joint name="hip" type="continuous"><parent link="base"/><child link="leg"/></joint>"#,
    ));
    assert!(
        msg.contains("link 'leg' <inertial> <inertia>") && msg.contains("triangle inequality"),
        "{msg}"
    );
    // Rotated off the axes (the same moments, with products of inertia), still caught.
    let msg = err(&robot(
        r#"<link name="leg"><inertial><mass value="1"/><inertia ixx="0.03" ixy="0.02" iyy="0.03" izz="0.01"/></inertial></link>
  <joint name="hip" type="continuous"><parent link="base"/><child link="leg"/></joint>"#,
    ));
    assert!(msg.contains("triangle inequality"), "{msg}");
}

#[test]
fn loop_is_rejected() {
    let msg = err(&robot(&format!(
        r#"<link name="a">{GOOD_LINK}</link><link name="b">{GOOD_LINK}</link>
  <joint name="j1" type="continuous"><parent link="base"/><child link="a"/></joint>
  <joint name="j2" type="continuous"><parent link="a"/><child link="b"/></joint>
  <joint name="j3" type="continuous"><parent link="b"/><child link="a"/></joint>"#
    )));
    assert!(msg.contains("joint 'j3'") && msg.contains("tree"), "{msg}");
    // A pure cycle with no root at all.
    let cyc = format!(
        r#"<robot name="c"><link name="a">{GOOD_LINK}</link><link name="b">{GOOD_LINK}</link>
  <joint name="j1" type="continuous"><parent link="a"/><child link="b"/></joint>
  <joint name="j2" type="continuous"><parent link="b"/><child link="a"/></joint></robot>"#
    );
    let msg = err(&cyc);
    assert!(msg.contains("loop"), "{msg}");
}

#[test]
fn malformed_xml_gives_the_line() {
    let msg = err("<robot name=\"t\">\n  <link name=\"base\">\n</robot>");
    assert!(
        msg.contains("robots/broken.urdf:3") && msg.contains("XML"),
        "{msg}"
    );
}

#[test]
fn other_mistakes_name_their_element() {
    for (body, want) in [
        (
            format!(
                r#"<link name="leg">{GOOD_LINK}</link><joint name="hip" type="revolute"><parent link="base"/><child link="nope"/></joint>"#
            ),
            "no link named 'nope'",
        ),
        (
            format!(
                r#"<link name="leg">{GOOD_LINK}</link><joint name="hip" type="revolute"><parent link="base"/><child link="leg"/></joint>"#
            ),
            "joint 'hip'",
        ),
        (
            format!(
                r#"<link name="leg">{GOOD_LINK}<collision><geometry><box size="1 2"/></geometry></collision></link><joint name="hip" type="continuous"><parent link="base"/><child link="leg"/></joint>"#
            ),
            "link 'leg' <collision> #1 <box>",
        ),
        (
            format!(
                r#"<link name="leg">{GOOD_LINK}</link><joint name="hip" type="continuous"><origin xyz="0 0 x"/><parent link="base"/><child link="leg"/></joint>"#
            ),
            "joint 'hip' <origin>",
        ),
    ] {
        let msg = err(&robot(&body));
        assert!(msg.contains(want), "expected '{want}' in: {msg}");
    }
}

#[test]
fn locked_joints_become_fixed() {
    let text = robot(&format!(
        r#"<link name="wheel">{GOOD_LINK}</link>
  <joint name="w" type="continuous"><origin xyz="0 0.2 0"/><parent link="base"/><child link="wheel"/></joint>"#
    ));
    let file = Path::new("t.urdf");
    let free = parse_urdf(
        &text,
        file,
        &LoadOptions {
            floating: true,
            ..Default::default()
        },
    )
    .unwrap();
    let locked = parse_urdf(
        &text,
        file,
        &LoadOptions {
            floating: true,
            locked: vec!["w".into()],
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(free.nv, 7);
    assert_eq!(locked.nv, 6);
    assert!((free.total_mass() - locked.total_mass()).abs() < 1e-12);
    // The merged wheel moves the base's centre of mass towards it.
    assert!((locked.body_inertia[0].com().y - 0.1).abs() < 1e-12);
    let bad = parse_urdf(
        &text,
        file,
        &LoadOptions {
            floating: true,
            locked: vec!["nope".into()],
            ..Default::default()
        },
    );
    assert!(bad.unwrap_err().to_string().contains("locked joint 'nope'"));
}

#[test]
fn nesting_past_the_parsers_stack_is_refused_before_parsing() {
    // 20,000 levels overflowed the stack inside the XML parser.
    let deep = format!("{}{}", "<a>".repeat(20_000), "</a>".repeat(20_000));
    let e = err(&robot(&deep));
    assert!(e.contains("nested 20001 deep (at most 1000)"), "{e}");
    // Comments, CDATA, declarations and quoted '>' do not count as elements.
    let shallow = format!(
        "<!-- <a><a><a> --><![CDATA[<b><b>]]><c note=\"x > y\" other='<'/>{}{}",
        "<d>".repeat(900),
        "</d>".repeat(900)
    );
    let e = err(&robot(&shallow));
    assert!(!e.contains("nested"), "{e}");
}
