//! `[record]` and `[robot]`: the recorder and the robot stage.

use super::*;
use crate::{SegmentLimits, DEFAULT_SEGMENT_NS};

impl Cx<'_> {
    pub(super) fn record(&self, r: &raw::Record) -> Res<Record> {
        Ok(Record {
            chunk_duration_ms: self.int(
                &r.chunk_duration_ms,
                "record.chunk_duration_ms",
                500,
                10..=1000,
                "an integer in 10..=1000 (milliseconds)",
            )? as u64,
            compression: self.named(
                &r.compression,
                "record.compression",
                Compression::Zstd,
                &Compression::ALL,
                Compression::name,
            )?,
            sample_encoding: self.named(
                &r.sample_encoding,
                "record.sample_encoding",
                SampleEncoding::Codes,
                &SampleEncoding::ALL,
                SampleEncoding::name,
            )?,
            segments: SegmentLimits {
                max_bytes: self
                    .optional_num(
                        &r.segment_mb,
                        "record.segment_mb",
                        "a number in [0.1, 1000000] (MB, 10^6 bytes)",
                        |x| (0.1..=1e6).contains(&x),
                    )?
                    .map(|mb| (mb * 1e6).round() as u64),
                max_ns: self
                    .optional_num(
                        &r.segment_minutes,
                        "record.segment_minutes",
                        "a number in [0.05, 1440] (minutes)",
                        |x| (0.05..=1440.0).contains(&x),
                    )?
                    .map(|min| (min * 60e9).round() as u64)
                    .or(Some(DEFAULT_SEGMENT_NS)),
            },
            cpu: self.cpu(&r.cpu, "record.cpu")?,
        })
    }
    pub(super) fn robot_stage(
        &self,
        r: &raw::RobotStage,
        rc: &raw::Control,
        c: &Control,
    ) -> Res<RobotSettings> {
        #[derive(Clone, Copy, PartialEq)]
        enum Kind {
            None,
            Sim,
            Udp,
        }
        let kind = self.choice(
            &r.kind,
            "robot.kind",
            Kind::None,
            &[("none", Kind::None), ("sim", Kind::Sim), ("udp", Kind::Udp)],
        )?;
        let selected = match kind {
            Kind::None => "none",
            Kind::Sim => "sim",
            Kind::Udp => "udp",
        };
        if kind != Kind::Udp {
            self.unused_section(&r.udp, "robot.udp", "robot.kind", "udp", selected)?;
        }
        // Keys of the simulation only: written for another kind they would do nothing.
        if kind != Kind::Sim {
            for (span, key) in [
                (span_of(&r.respawn), "robot.respawn"),
                (span_of(&r.pid_rescue), "robot.pid_rescue"),
                (span_of(&r.seed), "robot.seed"),
            ] {
                if let Some(span) = span {
                    return Err(self.err(
                        Some(span),
                        key,
                        format!(
                            "applies only when robot.kind = \"sim\", but robot.kind is \
                             \"{selected}\"; remove it or set robot.kind = \"sim\""
                        ),
                    ));
                }
            }
        }
        // Both kinds follow the control stage's output (joints) or the FSM's
        // events, and passthrough runs neither stage.
        if kind != Kind::None && matches!(c.policy, Policy::Passthrough(_)) {
            return Err(self.err(
                later(&[span_of(&r.kind), span_of(&rc.policy)]),
                "robot.kind",
                format!(
                    "robot.kind = \"{selected}\" needs the fsm and control stages, which \
                     control.policy = \"passthrough\" does not run; expected robot.kind = \"none\""
                ),
            ));
        }
        if kind == Kind::Sim && !c.robot.enabled {
            return Err(self.err(
                span_of(&r.kind),
                "robot.kind",
                "robot.kind = \"sim\" walks on /control/joints, which control.robot.enabled \
                 = false turns off; expected control.robot.enabled = true (or robot.kind = \"none\")",
            ));
        }
        let kind = match kind {
            Kind::None => RobotKind::None,
            Kind::Sim => RobotKind::Sim,
            Kind::Udp => RobotKind::Udp(self.robot_udp(&r.udp, span_of(&r.kind))?),
        };
        Ok(RobotSettings {
            kind,
            respawn: self.named(
                &r.respawn,
                "robot.respawn",
                Respawn::Each,
                &Respawn::ALL,
                Respawn::name,
            )?,
            pid_rescue: r.pid_rescue.as_ref().is_some_and(|v| *v.get_ref()),
            publish_hz: self.num(
                &r.publish_hz,
                "robot.publish_hz",
                60.0,
                "a number in [50, 1000] (Hz)",
                |x| (50.0..=1000.0).contains(&x),
            )?,
            seed: self.int(
                &r.seed,
                "robot.seed",
                1,
                0..=i128::from(u64::MAX),
                "a non-negative integer",
            )? as u64,
            cpu: self.cpu(&r.cpu, "robot.cpu")?,
        })
    }

    pub(super) fn robot_udp(
        &self,
        u: &Field<raw::RobotUdp>,
        kind: Option<Range<usize>>,
    ) -> Res<RobotUdp> {
        let Some(section) = u else {
            return Err(self.err(
                kind,
                "robot.udp",
                "robot.kind = \"udp\" needs a [robot.udp] section with address and listen_port",
            ));
        };
        let t = section.get_ref();
        let port_of = |f: &Field<Int>, key: &str| -> Res<Option<u16>> {
            if f.is_none() {
                return Ok(None);
            }
            Ok(Some(
                self.int(f, key, 0, 1..=65_535, "a UDP port in 1..=65535")? as u16,
            ))
        };
        let Some(address) = &t.address else {
            return Err(self.err(
                Some(section.span()),
                "robot.udp.address",
                "missing: expected the robot's \"IP:port\" (or a host with robot.udp.port)",
            ));
        };
        let written = address.get_ref().trim();
        let given_port = port_of(&t.port, "robot.udp.port")?;
        // "IP:port" (IPv6 as "[::1]:port") or "host:port" carries its port; a bare
        // IP address or host name takes robot.udp.port.
        let host_name = |h: &str| {
            !h.is_empty()
                && h.chars()
                    .all(|ch| ch.is_ascii_alphanumeric() || matches!(ch, '.' | '-'))
        };
        let with_port = match written.parse::<std::net::SocketAddr>() {
            Ok(sa) => Some((sa.ip().to_string(), sa.port())),
            Err(_) => written
                .rsplit_once(':')
                .filter(|(h, _)| host_name(h))
                .and_then(|(h, p)| Some((h.to_owned(), p.parse::<u16>().ok()?))),
        };
        let (host, port) = match with_port {
            Some((host, p)) => {
                if let Some(extra) = &t.port {
                    return Err(self.err(
                        Some(extra.span()),
                        "robot.udp.port",
                        format!(
                            "robot.udp.address {} already names port {p}; expected one of the two",
                            self.found(&address.span()),
                        ),
                    ));
                }
                if p == 0 {
                    return Err(self.expected(address, "robot.udp.address", "a port in 1..=65535"));
                }
                (host, p)
            }
            None => {
                if written.parse::<std::net::IpAddr>().is_err() && !host_name(written) {
                    return Err(self.expected(
                        address,
                        "robot.udp.address",
                        "\"IP:port\", an IP address or a host name",
                    ));
                }
                let Some(p) = given_port else {
                    return Err(self.err(
                        Some(address.span()),
                        "robot.udp.address",
                        format!(
                            "{} names no port; expected \"IP:port\" or robot.udp.port",
                            self.found(&address.span())
                        ),
                    ));
                };
                (written.to_owned(), p)
            }
        };
        let Some(listen_port) = port_of(&t.listen_port, "robot.udp.listen_port")? else {
            return Err(self.err(
                Some(section.span()),
                "robot.udp.listen_port",
                "missing: expected the local UDP port the robot sends its state to",
            ));
        };
        Ok(RobotUdp {
            host,
            port,
            listen_port,
        })
    }
}
