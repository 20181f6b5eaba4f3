//! The plot's data, taken in one tick record at a time ([`PlotData`]): each
//! trace a min/max envelope over time buckets ([`Envelope`]), as plotting
//! tools draw long traces, so that an hour's run costs what a minute's does.

use std::ops::Range;

use rig_model::record::TickRecord;

/// Buckets an envelope keeps at most: two per column the traces are drawn
/// at, so a bucket is never wider than a column.
pub const ENVELOPE_BUCKETS: usize = 2 * super::render::PLOT_COLUMNS;

/// A point of a trace and its place in the trace.
type Indexed = (u64, (f64, f64));

/// What a bucket of a trace keeps: its first, lowest, highest and last
/// finite point, and its first non-finite one (a break in the line).
#[derive(Debug, Clone, Copy)]
struct Bucket {
    first: Option<Indexed>,
    lo: Option<Indexed>,
    hi: Option<Indexed>,
    last: Option<Indexed>,
    gap: Option<Indexed>,
}

impl Bucket {
    fn of(point: Indexed) -> Self {
        let finite = point.1.1.is_finite().then_some(point);
        Bucket {
            first: finite,
            lo: finite,
            hi: finite,
            last: finite,
            gap: if finite.is_some() { None } else { Some(point) },
        }
    }

    /// `later`'s points come after this one's.
    fn merge(&mut self, later: &Bucket) {
        let y = |p: Option<Indexed>| p.map(|p| p.1.1);
        self.first = self.first.or(later.first);
        // On a tie the earlier point stays.
        if later.lo.is_some() && (self.lo.is_none() || y(later.lo) < y(self.lo)) {
            self.lo = later.lo;
        }
        if later.hi.is_some() && (self.hi.is_none() || y(later.hi) > y(self.hi)) {
            self.hi = later.hi;
        }
        self.last = later.last.or(self.last);
        self.gap = self.gap.or(later.gap);
    }

    fn points(&self, out: &mut Vec<(f64, f64)>) {
        let mut kept: Vec<Indexed> = [self.first, self.lo, self.hi, self.last, self.gap]
            .into_iter()
            .flatten()
            .collect();
        kept.sort_by_key(|p| p.0);
        kept.dedup_by_key(|p| p.0);
        out.extend(kept.into_iter().map(|p| p.1));
    }
}

/// A trace reduced to [`ENVELOPE_BUCKETS`] buckets of time from 0: when a
/// point lies past the last bucket, neighbouring buckets merge and each
/// covers twice the time. Each bucket keeps the first, lowest, highest and
/// last point, in time order, so no peak or step is lost, and where the
/// trace has a non-finite value it stays broken.
#[derive(Debug, Clone)]
pub struct Envelope {
    span_s: f64,
    buckets: Vec<Option<Bucket>>,
    points: u64,
}

impl Default for Envelope {
    fn default() -> Self {
        Envelope {
            span_s: 1.0,
            buckets: vec![None; ENVELOPE_BUCKETS],
            points: 0,
        }
    }
}

impl Envelope {
    pub fn push(&mut self, time_s: f64, y: f64) {
        let point = (self.points, (time_s, y));
        self.points += 1;
        let t = if time_s.is_finite() {
            time_s.max(0.0)
        } else {
            0.0
        };
        while t >= self.span_s {
            self.widen();
        }
        let index =
            ((t / self.span_s * ENVELOPE_BUCKETS as f64) as usize).min(ENVELOPE_BUCKETS - 1);
        match &mut self.buckets[index] {
            Some(bucket) => bucket.merge(&Bucket::of(point)),
            empty => *empty = Some(Bucket::of(point)),
        }
    }

    /// Twice the time per bucket: each pair of buckets merged.
    fn widen(&mut self) {
        let merged: Vec<Option<Bucket>> = self
            .buckets
            .chunks(2)
            .map(|pair| match (pair[0], pair[1]) {
                (Some(mut a), Some(b)) => {
                    a.merge(&b);
                    Some(a)
                }
                (a, b) => a.or(b),
            })
            .collect();
        self.buckets = merged;
        self.buckets.resize(ENVELOPE_BUCKETS, None);
        self.span_s *= 2.0;
    }

    /// The kept points, in time order (at most 5 per bucket).
    pub fn points(&self) -> Vec<(f64, f64)> {
        let mut out = Vec::new();
        for bucket in self.buckets.iter().flatten() {
            bucket.points(&mut out);
        }
        out
    }
}

/// One envelope per plotted series.
#[derive(Debug, Clone, Default)]
pub struct Series {
    pub drum_kmh: Envelope,
    pub wheel_kmh: Envelope,
    pub load_cell_n: Envelope,
    pub load_transfer_n: Envelope,
    /// Relative to the first record, mm.
    pub actuator_mm: Envelope,
    pub emulated_mm: Envelope,
    pub supply_bar: Envelope,
    pub brake_bar: Envelope,
    pub demand_bar: Envelope,
    pub slip: Envelope,
}

/// What the plot of a run draws, taken in one tick record at a time
/// ([`Self::push`], in tick order).
#[derive(Debug, Clone, Default)]
pub struct PlotData {
    pub series: Series,
    /// The first and the second record's time, and the last one's, s.
    first_time_s: Option<f64>,
    second_time_s: Option<f64>,
    pub last_time_s: Option<f64>,
    /// The first record's actuator and emulated positions, m.
    origin_m: Option<(f64, f64)>,
    /// The braking intervals closed so far, and the open one's start, s.
    braking: Vec<Range<f64>>,
    braking_since_s: Option<f64>,
    pub any_demand: bool,
}

impl PlotData {
    pub fn from_records(records: &[TickRecord]) -> Self {
        let mut data = PlotData::default();
        records.iter().for_each(|r| data.push(r));
        data
    }

    pub fn push(&mut self, r: &TickRecord) {
        let t = r.time_s;
        match (self.first_time_s, self.second_time_s) {
            (None, _) => self.first_time_s = Some(t),
            (Some(_), None) => self.second_time_s = Some(t),
            _ => {}
        }
        self.last_time_s = Some(t);
        let (z0, e0) = *self
            .origin_m
            .get_or_insert((r.actuator_position_m, r.emulated_position_m));
        match (r.phase.braking(), self.braking_since_s) {
            (true, None) => self.braking_since_s = Some(t),
            (false, Some(start)) => {
                self.braking.push(start..t);
                self.braking_since_s = None;
            }
            _ => {}
        }
        self.any_demand |= r.pressure_demand_bar.is_finite();
        let s = &mut self.series;
        s.drum_kmh.push(t, r.drum_speed_m_per_s * 3.6);
        s.wheel_kmh.push(t, r.wheel_speed_m_per_s * 3.6);
        s.load_cell_n.push(t, r.load_cell_force_n);
        s.load_transfer_n.push(t, r.load_transfer_n);
        s.actuator_mm.push(t, (r.actuator_position_m - z0) * 1e3);
        s.emulated_mm.push(t, (r.emulated_position_m - e0) * 1e3);
        s.supply_bar.push(t, r.supply_pressure_bar);
        s.brake_bar.push(t, r.brake_pressure_bar);
        s.demand_bar.push(t, r.pressure_demand_bar);
        s.slip.push(t, r.slip);
    }

    /// The tick period, from the first two records (1 ms without).
    pub fn period_s(&self) -> f64 {
        match (self.first_time_s, self.second_time_s) {
            (Some(a), Some(b)) => b - a,
            _ => 1e-3,
        }
    }

    /// The first and last record's times, s.
    pub fn time_range_s(&self) -> Option<(f64, f64)> {
        self.first_time_s.zip(self.last_time_s)
    }

    /// The time intervals with the brake applied, s (the last one open
    /// until a period past the last record).
    pub fn braking(&self) -> Vec<Range<f64>> {
        let mut out = self.braking.clone();
        if let (Some(start), Some(last)) = (self.braking_since_s, self.last_time_s) {
            out.push(start..last + self.period_s());
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_envelope_keeps_its_buckets_however_long_the_trace() {
        for hours in [0.01, 1.0] {
            let ticks = (hours * 3600.0 * 1000.0) as u64;
            let mut envelope = Envelope::default();
            for tick in 0..ticks {
                let t = tick as f64 / 1000.0;
                envelope.push(t, (t * 7.0).sin());
            }
            let points = envelope.points();
            assert!(
                points.len() <= 4 * ENVELOPE_BUCKETS,
                "{hours} h: {} points",
                points.len()
            );
            assert!(
                points.len() >= ENVELOPE_BUCKETS,
                "{hours} h: {}",
                points.len()
            );
            assert!(points.windows(2).all(|w| w[0].0 <= w[1].0), "in time order");
            let (lo, hi) = points.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
                (lo.min(p.1), hi.max(p.1))
            });
            assert!(lo < -0.999 && hi > 0.999, "the peaks are kept: {lo} {hi}");
        }
    }

    #[test]
    fn an_envelope_keeps_every_point_of_a_short_trace_a_spike_and_a_break() {
        let mut envelope = Envelope::default();
        let ys = [1.0, 2.0, f64::NAN, 3.0, 100.0, 3.0];
        for (i, y) in ys.iter().enumerate() {
            envelope.push(i as f64 * 0.1, *y);
        }
        let points = envelope.points();
        assert_eq!(points.len(), ys.len());
        assert!(points[2].1.is_nan());
        // A long flat trace with one spike: the spike survives the merges.
        let mut envelope = Envelope::default();
        for tick in 0..600_000u64 {
            let y = if tick == 345_678 { 50.0 } else { 1.0 };
            envelope.push(tick as f64 / 1000.0, y);
        }
        assert!(envelope.points().iter().any(|p| p.1 == 50.0));
    }
}
