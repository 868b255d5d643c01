//! A person's corrections as `hybrot train` takes them: `--map 3=PY,5=noise`
//! (class → neuron) and `--roles lvn,pdn,unused` (one electrode role per
//! channel), parsed and checked here so that the live and offline trainings and
//! the CLI read them one way.

use hybrot_algo::{ElectrodeRole, Label};

use crate::{ModelFile, SortError};

fn refused(reason: String) -> SortError {
    SortError::Request(reason)
}

/// "3=PY,5=noise" → [(3, PY), (5, noise)], each class below `classes`.
pub fn parse_map(text: &str, classes: usize) -> Result<Vec<(usize, Label)>, SortError> {
    let mut out = Vec::new();
    for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (class, neuron) = item
            .split_once('=')
            .ok_or_else(|| refused(format!("--map {item:?}: expected CLASS=NEURON, e.g. 3=PY")))?;
        let class: usize = class
            .trim()
            .parse()
            .map_err(|_| refused(format!("--map {item:?}: {class:?} is not a class number")))?;
        if class >= classes {
            return Err(refused(format!(
                "--map {item:?}: the model has classes 0 to {}",
                classes.saturating_sub(1)
            )));
        }
        let neuron = Label::from_name(neuron.trim()).ok_or_else(|| {
            refused(format!(
                "--map {item:?}: expected LP, PY, PD or noise after '='"
            ))
        })?;
        if out.iter().any(|&(c, _)| c == class) {
            return Err(refused(format!("--map names class {class} twice")));
        }
        out.push((class, neuron));
    }
    if out.is_empty() {
        return Err(refused("--map is empty: expected CLASS=NEURON,...".into()));
    }
    Ok(out)
}

/// Applies a map to a trained model's classes and records each change in the
/// model (a map is the person's, so the model says so).
pub fn apply_map(model: &mut ModelFile, map: &[(usize, Label)]) -> Result<(), SortError> {
    let classes = model.classes.len();
    for &(class, neuron) in map {
        let slot = model.classes.get_mut(class).ok_or_else(|| {
            refused(format!(
                "--map {class}={neuron}: the model has classes 0 to {}",
                classes.saturating_sub(1)
            ))
        })?;
        let was = std::mem::replace(slot, neuron.name().to_string());
        model
            .training
            .mapping_overrides
            .push(format!("{class}={} (was {was})", neuron.name()));
    }
    Ok(())
}

/// `--roles lvn,pdn,unused`: one electrode role per recorded channel, one of
/// them the lvn.
pub fn parse_roles(text: &str, channels: usize) -> Result<Vec<ElectrodeRole>, SortError> {
    let roles = text
        .split(',')
        .map(|name| {
            let name = name.trim();
            ElectrodeRole::from_name(name).ok_or_else(|| {
                refused(format!(
                    "--roles: {name:?} is not a role (expected one of {})",
                    ElectrodeRole::ALL.map(ElectrodeRole::name).join(", ")
                ))
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    if roles.len() != channels {
        return Err(refused(format!(
            "--roles: {} roles given, the recording has {channels} channels (one role each)",
            roles.len()
        )));
    }
    if !roles.contains(&ElectrodeRole::Lvn) {
        return Err(refused(
            "--roles: no channel is the lvn (the spike sorter sorts an lvn)".into(),
        ));
    }
    Ok(roles)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn roles_parse_one_per_channel_and_need_an_lvn() {
        assert_eq!(
            parse_roles("lvn, unused,pd-intracellular", 3).unwrap(),
            vec![
                ElectrodeRole::Lvn,
                ElectrodeRole::Unused,
                ElectrodeRole::PdIntracellular
            ]
        );
        for bad in [
            "",
            "lvn,pdn",
            "lvn,pdn,xyz",
            "pdn,unused,unused",
            "lvn,,pdn",
        ] {
            assert!(parse_roles(bad, 3).is_err(), "{bad}");
        }
    }

    #[test]
    fn map_parses_and_refuses_what_it_cannot_apply() {
        assert_eq!(
            parse_map("3=PY, 0=noise", 5).unwrap(),
            vec![(3, Label::Py), (0, Label::Noise)]
        );
        for bad in ["", "3", "x=PY", "9=PY", "1=XY", "1=PY,1=PD"] {
            assert!(parse_map(bad, 5).is_err(), "{bad}");
        }
    }
}
