//! Reading URDF text into a checked robot description, apart from the kinematics built on it
//! (Pinocchio's parsers/algorithms split): a tolerant pass for what real files contain and
//! `urdf-rs` rejects ([`sanitize_urdf`]), the uniqueness and reference checks of links and joints,
//! and the walk from a tip link up to a base link.

use std::collections::HashMap;

use crate::error::{Error, Result};

/// Makes real-world URDF text acceptable to `urdf-rs`: drops `<texture>` elements without a
/// `filename` and gives `<limit>` elements a missing `velocity` or `effort` the value 0.
/// Comments are copied unchanged.
pub(crate) fn sanitize_urdf(text: &str) -> String {
    let mut out = String::with_capacity(text.len() + 64);
    let mut rest = text;
    while let Some(i) = rest.find('<') {
        out.push_str(&rest[..i]);
        rest = &rest[i..];
        if rest.starts_with("<!--") {
            let end = rest.find("-->").map(|e| e + 3).unwrap_or(rest.len());
            out.push_str(&rest[..end]);
            rest = &rest[end..];
            continue;
        }
        let end = tag_end(rest);
        let tag = &rest[..end];
        let name_end = tag[1..]
            .find(|c: char| c.is_whitespace() || c == '/' || c == '>')
            .map(|e| e + 1)
            .unwrap_or(tag.len());
        let name = &tag[1..name_end];
        rest = &rest[end..];
        match name {
            "texture" if !tag.contains("filename") => {
                if !tag.trim_end_matches('>').ends_with('/') {
                    // <texture ...></texture>: skip through the closing tag.
                    if let Some(close) = rest.find("</texture>") {
                        rest = &rest[close + "</texture>".len()..];
                    }
                }
            }
            "limit" => {
                let mut tag = tag.to_owned();
                for attr in ["velocity", "effort"] {
                    if !has_attr(&tag, attr) {
                        tag.insert_str(name_end, &format!(" {attr}=\"0\""));
                    }
                }
                out.push_str(&tag);
            }
            _ => out.push_str(tag),
        }
    }
    out.push_str(rest);
    out
}

/// Length of the tag starting at `s[0] == '<'`, through its `>` (quotes respected).
fn tag_end(s: &str) -> usize {
    let mut quote: Option<char> = None;
    for (i, c) in s.char_indices() {
        match (quote, c) {
            (None, '"' | '\'') => quote = Some(c),
            (Some(q), c) if c == q => quote = None,
            (None, '>') => return i + 1,
            _ => {}
        }
    }
    s.len()
}

fn has_attr(tag: &str, attr: &str) -> bool {
    let mut search = tag;
    while let Some(i) = search.find(attr) {
        let before = search[..i].chars().last();
        let after = search[i + attr.len()..].trim_start().starts_with('=');
        if before.is_some_and(char::is_whitespace) && after {
            return true;
        }
        search = &search[i + attr.len()..];
    }
    false
}

/// The value of attribute `attr` of a start tag, if present.
fn attr_value<'t>(tag: &'t str, attr: &str) -> Option<&'t str> {
    let mut search = 0;
    while let Some(i) = tag[search..].find(attr).map(|i| i + search) {
        let before = tag[..i].chars().last();
        let rest = tag[i + attr.len()..].trim_start();
        if before.is_some_and(char::is_whitespace) && rest.starts_with('=') {
            let rest = rest[1..].trim_start();
            let q = rest.chars().next()?;
            if q == '"' || q == '\'' {
                return rest[1..].find(q).map(|e| &rest[1..1 + e]);
            }
            return None;
        }
        search = i + attr.len();
    }
    None
}

/// Checks of the raw text that `urdf-rs` cannot make once it has filled in defaults:
/// an unexpanded xacro expression (`${...}`, `$(...)`) names its element and attribute, and a
/// revolute or prismatic joint without `<limit>` is an error (the URDF specification requires
/// one; `continuous` is the unlimited revolute type). `<transmission>` and `<gazebo>` blocks,
/// whose `<joint>` elements are references, are skipped.
pub(crate) fn check_text(text: &str, source: Option<&str>) -> Result<()> {
    let mut rest = text;
    let mut skip_until: Option<&str> = None;
    // The joint being read: (name, type, has a <limit>).
    let mut joint: Option<(String, String, bool)> = None;
    let mut element = String::from("robot");
    while let Some(i) = rest.find('<') {
        rest = &rest[i..];
        if rest.starts_with("<!--") {
            let end = rest.find("-->").map(|e| e + 3).unwrap_or(rest.len());
            rest = &rest[end..];
            continue;
        }
        let end = tag_end(rest);
        let tag = &rest[..end];
        rest = &rest[end..];
        let name_end = tag[1..]
            .find(|c: char| c.is_whitespace() || c == '/' || c == '>')
            .map(|e| e + 1)
            .unwrap_or(tag.len());
        let closing = tag.starts_with("</");
        let name = if closing {
            let n = &tag[2..];
            let e = n
                .find(|c: char| c.is_whitespace() || c == '>')
                .unwrap_or(n.len());
            &tag[1..2 + e]
        } else {
            &tag[1..name_end]
        };
        if let Some(close) = skip_until {
            if name == close {
                skip_until = None;
            }
            continue;
        }
        let self_closing = tag.trim_end_matches('>').ends_with('/');
        if let Some(at) = tag.find("${").or_else(|| tag.find("$(")) {
            let attr = tag[..at]
                .rfind('=')
                .and_then(|eq| tag[..eq].trim_end().rsplit(char::is_whitespace).next())
                .unwrap_or("?");
            let expr: String = tag[at..]
                .chars()
                .take_while(|c| *c != '"' && *c != '\'')
                .collect();
            let owner = match (&joint, attr_value(tag, "name")) {
                (_, Some(n)) => format!("<{name} name=\"{n}\">"),
                (Some((j, _, _)), None) => format!("<{name}> of joint '{j}'"),
                (None, None) => format!("<{name}> in {element}"),
            };
            return Err(Error::urdf(
                source,
                format!(
                    "{owner}: attribute {attr}=\"{expr}...\" holds an unexpanded xacro expression; run xacro first (xacro model.urdf.xacro > model.urdf)"
                ),
            ));
        }
        match name {
            "transmission" | "gazebo" if !self_closing => {
                skip_until = Some(if name == "gazebo" {
                    "/gazebo"
                } else {
                    "/transmission"
                })
            }
            "joint" if !self_closing => {
                let n = attr_value(tag, "name").unwrap_or("").to_owned();
                element = format!("joint '{n}'");
                joint = Some((n, attr_value(tag, "type").unwrap_or("").to_owned(), false));
            }
            "link" => {
                element = format!("link '{}'", attr_value(tag, "name").unwrap_or(""));
            }
            "limit" => {
                if let Some(j) = joint.as_mut() {
                    j.2 = true;
                }
            }
            "/joint" => {
                if let Some((n, t, false)) = joint.take()
                    && (t == "revolute" || t == "prismatic")
                {
                    return Err(Error::urdf(
                        source,
                        format!(
                            "joint '{n}' is {t} but has no <limit lower=... upper=... effort=... velocity=...>; the URDF specification requires one (use type=\"continuous\" for an unlimited revolute joint)"
                        ),
                    ));
                }
            }
            _ => {}
        }
    }
    Ok(())
}

/// Link names in `names` closest to `wanted` (edit distance), for "did you mean" hints.
fn close_matches<'a>(wanted: &str, names: impl Iterator<Item = &'a str>) -> Vec<String> {
    fn dist(a: &str, b: &str) -> usize {
        let b: Vec<char> = b.chars().collect();
        let mut prev: Vec<usize> = (0..=b.len()).collect();
        for (i, ca) in a.chars().enumerate() {
            let mut cur = vec![i + 1; b.len() + 1];
            for (j, cb) in b.iter().enumerate() {
                cur[j + 1] = (prev[j] + usize::from(ca != *cb))
                    .min(prev[j + 1] + 1)
                    .min(cur[j] + 1);
            }
            prev = cur;
        }
        prev[b.len()]
    }
    let mut scored: Vec<(usize, &str)> = names.map(|n| (dist(wanted, n), n)).collect();
    scored.sort();
    scored
        .into_iter()
        .take(3)
        .filter(|(d, _)| *d <= wanted.len().max(3))
        .map(|(_, n)| n.to_owned())
        .collect()
}

/// Parses URDF text (after [`sanitize_urdf`]) and checks that link and joint names are unique,
/// that every joint's links exist and that no link has two parent joints. `source` names the file
/// in errors. Returns the robot and, per child link, the index of its parent joint.
pub(crate) fn read_robot(
    text: &str,
    source: Option<&str>,
) -> Result<(urdf_rs::Robot, HashMap<String, usize>)> {
    check_text(text, source)?;
    let robot = urdf_rs::read_from_string(&sanitize_urdf(text))
        .map_err(|e| Error::urdf(source, format!("malformed URDF: {e}")))?;
    for j in &robot.joints {
        check_joint_numbers(j, source)?;
    }
    let mut link_names = HashMap::new();
    for l in &robot.links {
        if link_names.insert(l.name.as_str(), ()).is_some() {
            return Err(Error::urdf(
                source,
                format!("link name '{}' appears twice", l.name),
            ));
        }
    }
    let mut joint_names = HashMap::new();
    let mut parent_joint: HashMap<&str, usize> = HashMap::new();
    for (i, j) in robot.joints.iter().enumerate() {
        if joint_names.insert(j.name.as_str(), ()).is_some() {
            return Err(Error::urdf(
                source,
                format!("joint name '{}' appears twice", j.name),
            ));
        }
        for (role, link) in [("parent", &j.parent.link), ("child", &j.child.link)] {
            if !link_names.contains_key(link.as_str()) {
                return Err(Error::urdf(
                    source,
                    format!("joint '{}': {role} link '{link}' is not defined", j.name),
                ));
            }
        }
        if let Some(other) = parent_joint.insert(j.child.link.as_str(), i) {
            return Err(Error::urdf(
                source,
                format!(
                    "link '{}' is the child of two joints ('{}' and '{}')",
                    j.child.link, robot.joints[other].name, j.name
                ),
            ));
        }
    }
    let parent_joint = parent_joint
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v))
        .collect();
    Ok((robot, parent_joint))
}

/// Every number of a joint is finite (`<origin>`, `<axis>`, `<limit>` bounds) and `lower <=
/// upper` for the limited types; errors name the joint and the attribute.
fn check_joint_numbers(j: &urdf_rs::Joint, source: Option<&str>) -> Result<()> {
    let bad = |what: &str, v: &[f64]| {
        Error::urdf(
            source,
            format!("joint '{}': {what} {v:?} is not finite", j.name),
        )
    };
    if j.origin.xyz.iter().any(|v| !v.is_finite()) {
        return Err(bad("<origin xyz>", &j.origin.xyz[..]));
    }
    if j.origin.rpy.iter().any(|v| !v.is_finite()) {
        return Err(bad("<origin rpy>", &j.origin.rpy[..]));
    }
    if j.axis.xyz.iter().any(|v| !v.is_finite()) {
        return Err(bad("<axis xyz>", &j.axis.xyz[..]));
    }
    if matches!(
        j.joint_type,
        urdf_rs::JointType::Revolute | urdf_rs::JointType::Prismatic
    ) {
        let (lo, hi) = (j.limit.lower, j.limit.upper);
        if !lo.is_finite() || !hi.is_finite() {
            return Err(bad("<limit lower upper>", &[lo, hi]));
        }
        if lo > hi {
            return Err(Error::urdf(
                source,
                format!(
                    "joint '{}': <limit lower=\"{lo}\" upper=\"{hi}\"> has lower > upper",
                    j.name
                ),
            ));
        }
    }
    Ok(())
}

/// The joints (indices into `robot.joints`) on the path from `base` down to `tip`, in order;
/// an error names an unknown link (with close matches) or a base that is not an ancestor of the tip.
pub(crate) fn path_down(
    robot: &urdf_rs::Robot,
    parent_joint: &HashMap<String, usize>,
    base: &str,
    tip: &str,
    source: Option<&str>,
) -> Result<Vec<usize>> {
    let link_names: HashMap<&str, ()> = robot.links.iter().map(|l| (l.name.as_str(), ())).collect();
    for (role, name) in [("base", base), ("tip", tip)] {
        if !link_names.contains_key(name) {
            let hint = close_matches(name, robot.links.iter().map(|l| l.name.as_str()));
            return Err(Error::urdf(
                source,
                format!(
                    "unknown {role} link '{name}'{}",
                    if hint.is_empty() {
                        String::new()
                    } else {
                        format!("; did you mean {}?", hint.join(", "))
                    }
                ),
            ));
        }
    }
    // Walk up from the tip to the base.
    let mut path_rev = Vec::new();
    let mut link = tip;
    let mut steps = 0;
    while link != base {
        let Some(&ji) = parent_joint.get(link) else {
            return Err(Error::urdf(
                source,
                format!(
                    "no path from base '{base}' down to tip '{tip}': '{base}' is not an ancestor of '{tip}' in the URDF tree (walking up from the tip reached the root '{link}')"
                ),
            ));
        };
        path_rev.push(ji);
        link = robot.joints[ji].parent.link.as_str();
        steps += 1;
        if steps > robot.joints.len() {
            return Err(Error::urdf(source, "the joint graph has a cycle"));
        }
    }
    path_rev.reverse();
    let path = path_rev;

    Ok(path)
}

/// The one link that is no joint's child; a URDF with several (a forest) is an error naming them.
pub(crate) fn root_link<'r>(
    robot: &'r urdf_rs::Robot,
    parent_joint: &HashMap<String, usize>,
    source: Option<&str>,
) -> Result<&'r str> {
    let roots: Vec<&str> = robot
        .links
        .iter()
        .map(|l| l.name.as_str())
        .filter(|l| !parent_joint.contains_key(*l))
        .collect();
    match roots[..] {
        [root] => Ok(root),
        _ => Err(Error::urdf(
            source,
            format!(
                "the URDF has {} root links ({}); a robot is one tree with one root",
                roots.len(),
                roots.join(", ")
            ),
        )),
    }
}

/// One joint of a [`UrdfSummary`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct JointSummary {
    /// Joint name.
    pub name: String,
    /// `revolute`, `continuous`, `prismatic`, `fixed`, `floating` or `planar`.
    pub kind: String,
    /// Parent link.
    pub parent: String,
    /// Child link.
    pub child: String,
    /// Lower limit (revolute and prismatic joints; -inf for continuous ones).
    pub lower: Option<f64>,
    /// Upper limit (revolute and prismatic joints; +inf for continuous ones).
    pub upper: Option<f64>,
}

/// What a URDF holds, checked as the planner checks it: its links, its joints with types and
/// limits, its root and the chains from the root to each leaf link (`taskseq inspect model.urdf`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct UrdfSummary {
    /// `<robot name>`.
    pub name: String,
    /// The root link.
    pub root: String,
    /// Link names, file order.
    pub links: Vec<String>,
    /// Joints, file order.
    pub joints: Vec<JointSummary>,
    /// For each leaf link (a link with no child), the links from the root down to it.
    pub chains: Vec<Vec<String>>,
    /// Movable (revolute, continuous, prismatic) joints on each chain, same order.
    pub chain_dofs: Vec<usize>,
}

impl UrdfSummary {
    /// Reads and checks URDF text (`source` names the file in errors).
    pub fn parse(text: &str, source: Option<&str>) -> Result<UrdfSummary> {
        let (robot, parent_joint) = read_robot(text, source)?;
        let root = root_link(&robot, &parent_joint, source)?;
        let joints: Vec<JointSummary> = robot
            .joints
            .iter()
            .map(|j| {
                use urdf_rs::JointType as T;
                let (lower, upper) = match j.joint_type {
                    T::Revolute | T::Prismatic => (Some(j.limit.lower), Some(j.limit.upper)),
                    T::Continuous => (Some(f64::NEG_INFINITY), Some(f64::INFINITY)),
                    _ => (None, None),
                };
                JointSummary {
                    name: j.name.clone(),
                    kind: format!("{:?}", j.joint_type).to_lowercase(),
                    parent: j.parent.link.clone(),
                    child: j.child.link.clone(),
                    lower,
                    upper,
                }
            })
            .collect();
        let has_child: std::collections::HashSet<&str> = robot
            .joints
            .iter()
            .map(|j| j.parent.link.as_str())
            .collect();
        let mut chains = Vec::new();
        let mut chain_dofs = Vec::new();
        for leaf in robot
            .links
            .iter()
            .map(|l| l.name.as_str())
            .filter(|l| !has_child.contains(l))
        {
            let mut links = vec![leaf.to_owned()];
            let mut dofs = 0;
            let mut link = leaf;
            while let Some(&ji) = parent_joint.get(link) {
                let j = &robot.joints[ji];
                dofs += usize::from(matches!(
                    j.joint_type,
                    urdf_rs::JointType::Revolute
                        | urdf_rs::JointType::Continuous
                        | urdf_rs::JointType::Prismatic
                ));
                link = j.parent.link.as_str();
                links.push(link.to_owned());
            }
            links.reverse();
            chains.push(links);
            chain_dofs.push(dofs);
        }
        Ok(UrdfSummary {
            name: robot.name.clone(),
            root: root.to_owned(),
            links: robot.links.iter().map(|l| l.name.clone()).collect(),
            joints,
            chains,
            chain_dofs,
        })
    }
}
