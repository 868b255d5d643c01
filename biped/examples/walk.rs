//! How far gaits walk open loop on the simulated biped: the kinematic seed, the
//! authors' best genes and any genomes given, with the oscillators the control
//! stage runs (`Network::from_gait`, the authors' knees of robot.md).
//!
//! cargo run --release -p hybrot-biped --example walk -- [SECONDS] [--trace OUT.csv] [GENOME.toml ...]
//!
//! --trace writes the last gait's walk (control stage's oscillators) every 10th
//! physics step: t_s, x_m, y_m, gyro_rad, the four servo angles and targets.
//!
//! A GENOME.toml is `hybrot evolve`'s output (degrees; only the five genome keys
//! are read).

use std::time::Instant;

use hybrot_biped::walk::{self, WalkOutcome, CONTROL_HZ};
use hybrot_robot_control::oscillators::Gait;

fn genome_file(path: &str) -> Result<Gait, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{path}: {e}"))?;
    let value = |key: &str| -> Result<f64, String> {
        text.lines()
            .find_map(|l| {
                l.strip_prefix(key)?
                    .trim()
                    .strip_prefix('=')?
                    .trim()
                    .parse()
                    .ok()
            })
            .ok_or(format!("{path}: no {key}"))
    };
    Ok(Gait {
        hip_frequency_hz: value("hip_frequency_hz")?,
        hip_amplitude_rad: value("hip_amplitude_deg")?.to_radians(),
        knees_amplitude_rad: value("knees_amplitude_deg")?.to_radians(),
        phase_knee1_rad: value("phase_knee1_deg")?.to_radians(),
        phase_knee2_rad: value("phase_knee2_deg")?.to_radians(),
    })
}

fn show(o: &WalkOutcome) -> String {
    if o.fell {
        format!("{:+.4} m, fell at {:.2} s", o.distance_m, o.time_s)
    } else {
        format!("{:+.4} m, standing after {:.0} s", o.distance_m, o.time_s)
    }
}

fn main() -> Result<(), String> {
    let mut args = std::env::args().skip(1).peekable();
    let seconds = match args.peek().and_then(|a| a.parse::<f64>().ok()) {
        Some(s) => {
            args.next();
            s
        }
        None => 60.0,
    };
    let mut trace_to = None;
    if args.peek().map(String::as_str) == Some("--trace") {
        args.next();
        trace_to = args.next();
    }
    let mut gaits = vec![
        ("kinematic seed".to_string(), Gait::kinematic_seed()),
        (
            "authors' best genes".to_string(),
            Gait {
                hip_frequency_hz: 0.5,
                hip_amplitude_rad: 0.3130,
                knees_amplitude_rad: -0.4282,
                phase_knee1_rad: -0.2699,
                phase_knee2_rad: -0.2115,
            },
        ),
    ];
    for path in args {
        gaits.push((path.clone(), genome_file(&path)?));
    }
    println!("{seconds} s open loop, oscillators at {CONTROL_HZ} Hz");
    for (name, gait) in &gaits {
        let t = Instant::now();
        let ours =
            walk::distance_before_fall(gait, seconds, CONTROL_HZ, 0).map_err(|e| e.to_string())?;
        let wall = t.elapsed().as_secs_f64();
        println!("{name}: {} ({wall:.3} s wall)", show(&ours));
    }
    if let (Some(path), Some((name, gait))) = (trace_to, gaits.last()) {
        let mut csv = String::from(
            "t_s,x_m,y_m,gyro_rad,hip_l,hip_r,knee_l,knee_r,t_hip_l,t_hip_r,t_knee_l,t_knee_r\n",
        );
        let mut k = 0u64;
        walk::trace(gait, seconds, CONTROL_HZ, 0, |t, w| {
            k += 1;
            if k.is_multiple_of(10) {
                let s = w.state(0);
                let g = w.targets(0);
                csv.push_str(&format!(
                    "{t:.4},{:.5},{:.5},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4}\n",
                    s.x_m,
                    s.y_m,
                    s.gyro_rad,
                    s.servo_rad[0],
                    s.servo_rad[1],
                    s.servo_rad[2],
                    s.servo_rad[3],
                    g[0],
                    g[1],
                    g[2],
                    g[3]
                ));
            }
        })
        .map_err(|e| e.to_string())?;
        std::fs::write(&path, csv).map_err(|e| format!("{path}: {e}"))?;
        println!("trace of {name}: {path}");
    }
    Ok(())
}
