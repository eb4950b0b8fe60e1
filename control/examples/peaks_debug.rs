use rtdrive_control::scenario::{Scenario, Variant};
use rtdrive_control::sim;
use rtdrive_control::PlantInput;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let text = std::fs::read_to_string(&args[1]).unwrap();
    let mut s: Scenario = toml::from_str(&text).unwrap();
    if args.len() > 2 { s.variant = match args[2].as_str() { "native" => Variant::Native, "backstepping" => Variant::Backstepping, _ => s.variant }; }
    if args.len() > 3 { let d: f64 = args[3].parse::<f64>().unwrap().to_radians(); s.initial.x = Some(10.0*d.cos()); s.initial.y=Some(10.0*d.sin()); s.initial.theta=Some(d); s.limits.tau_v_max=None; s.limits.tau_omega_max=None;}
    let setup = s.build().unwrap();
    let mut m = [0.0f64; 8];
    let strides=[1usize,2,4,5,10,20,25,50,100,125,200,250,500]; let mut ms=vec![[0.0f64;8];strides.len()]; let mut k=0usize;
    let mut m1 = [0.0f64; 8];
    let mut first = None;
    sim::run(&setup, |r| {
        let c = r.applied.components();
        let (nu_app, w_app) = match r.applied { PlantInput::WheelSpeeds{right,left} => (setup.robot.wheel_radius*(right+left)/2.0, setup.robot.wheel_radius*(right-left)/setup.robot.axle_length), _ => (0.0,0.0)};
        let vals = [r.state.v, r.state.omega, c[0], c[1], r.step.designed.tau_v, r.step.designed.tau_omega, nu_app, w_app];
        for i in 0..8 { m[i] = m[i].max(vals[i].abs()); if r.t > 0.0 { m1[i] = m1[i].max(vals[i].abs()); } }
        for (j,st) in strides.iter().enumerate(){ if k % st == 0 { for i in 0..8 { ms[j][i]=ms[j][i].max(vals[i].abs()); } } } k+=1;
        if first.is_none() { first = Some(vals); }
    });
    for (j,st) in strides.iter().enumerate(){ println!("stride {st}: {:?}", ms[j]); }
    println!("all  {:?}\nk>=1 {:?}\nfirst {:?}", m, m1, first.unwrap());
}
