use hybrot_algo::oscillators::Gait;
use hybrot_biped::*;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mode = args.get(1).map(String::as_str).unwrap_or("stand");
    match mode {
        "stand" => {
            let mut w = World::new(WorldSettings { robots: 1, respawn: Respawn::Each, pid_rescue: None }, 0).unwrap();
            for k in 0..2400 {
                w.step(|f| println!("fall {f:?}"));
                if k % 240 == 0 { println!("{:.2} {:?}", w.time_s(), w.state(0)); }
            }
        }
        "servo" => {
            let mut w = World::new(WorldSettings { robots: 1, respawn: Respawn::Each, pid_rescue: None }, 0).unwrap();
            for _ in 0..240 { w.step(|_| {}); }
            let t: f64 = args[2].parse().unwrap();
            let j: usize = args[3].parse().unwrap();
            let mut tg = [0.0; 4]; tg[j] = t;
            w.set_targets(0, tg);
            let mut prev = w.state(0).servo_rad[j];
            for k in 0..240 { w.step(|f| println!("fall {f:?}"));
                let s = w.state(0);
                let vel = (s.servo_rad[j]-prev)/PHYSICS_STEP_S; prev = s.servo_rad[j];
                if k % 6 == 0 { println!("{:.3} ang {:.4} vel {:.2} gyro {:.3}", w.time_s(), s.servo_rad[j], vel, s.gyro_rad); } }
        }
        "signs" => {
            let best = Gait { hip_frequency_hz: 0.5, hip_amplitude_rad: 0.3130, knees_amplitude_rad: -0.4282, phase_knee1_rad: -0.2699, phase_knee2_rad: -0.2115 };
            for (name, g) in [("seed", Gait::kinematic_seed()), ("best", best)] {
                for md in [false, true] { for sh in [1.0, -1.0] { for sk in [1.0, -1.0] {
                    println!("{name} robot_md_knees {md} hip {sh} knee {sk}: {:?}", signs(&g, sh, sk, md, 60.0));
                }}}
            }
        }
        _ => {
            let g = match mode { "seed" => Gait::kinematic_seed(), _ => Gait { hip_frequency_hz: 0.5, hip_amplitude_rad: 0.3130, knees_amplitude_rad: -0.4282, phase_knee1_rad: -0.2699, phase_knee2_rad: -0.2115 } };
            let secs: f64 = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(60.0);
            let t0 = std::time::Instant::now();
            let mut k = 0u64;
            let o = walk::trace(&g, secs, 100.0, 0, |t, w| { k += 1; if k % 240 == 0 { let s = w.state(0); println!("{t:.1} x {:.4} y {:.4} gyro {:.3} servo {:.2?}", s.x_m, s.y_m, s.gyro_rad, s.servo_rad); } }).unwrap();
            println!("{o:?} in {:?}", t0.elapsed());
        }
    }
}

#[allow(dead_code)]
pub fn signs(g: &Gait, sh: f64, sk: f64, robot_md_knees: bool, secs: f64) -> (f64, bool, f64) {
    use hybrot_algo::oscillators::*;
    let mut net = Network::from_gait(g).unwrap();
    if robot_md_knees {
        for k in [KNEE1, KNEE2] {
            net.oscillators[k].amplitude_rad = g.knees_amplitude_rad / 2.0;
            net.oscillators[k].offset_rad = -g.knees_amplitude_rad / 2.0;
        }
    }
    let mut osc = CoupledOscillators::from_network(net).unwrap();
    let mut w = World::new(WorldSettings { robots: 1, respawn: Respawn::Each, pid_rescue: None }, 0).unwrap();
    let mut tick = 0u64;
    let n = (secs / PHYSICS_STEP_S) as u64;
    for s in 0..n {
        let t = s as f64 * PHYSICS_STEP_S;
        while tick as f64 * 0.01 <= t + 1e-12 { let j = osc.step(0.01); w.set_targets(0, [sh*j.hip_left, sh*j.hip_right, sk*j.knee1, sk*j.knee2]); tick += 1; }
        let mut fell = None;
        w.step(|f| fell = Some(f));
        if let Some(f) = fell { return (f.distance_m, true, f.t_s); }
    }
    (w.state(0).distance_m, false, w.time_s())
}
