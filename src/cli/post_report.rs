//! The track (GeoJSON) and the HTML report of `navfuse post`: a map of the forward and smoothed
//! solutions (and the reference), their σ and errors over time, the outage windows.

use navfuse::eval::plot::xy_svg;
use navfuse::nav::Solution;
use navfuse::nav::earth::Geodetic;
use std::fmt::Write as _;
use std::path::Path;

/// What the report draws, collected once per second of the solutions.
#[derive(Default)]
pub struct Trace {
    origin: Option<Geodetic>,
    next_f: f64,
    next_s: f64,
    /// (east, north) [m] from the first smoothed position.
    pub ne_fwd: Vec<(f64, f64)>,
    pub ne_sm: Vec<(f64, f64)>,
    pub ne_ref: Vec<(f64, f64)>,
    /// (t from the start, horizontal σ) [s, m].
    pub sig_fwd: Vec<(f64, f64)>,
    pub sig_sm: Vec<(f64, f64)>,
    /// (t from the start, horizontal error) [s, m], with a reference.
    pub err_fwd: Vec<(f64, f64)>,
    pub err_sm: Vec<(f64, f64)>,
    /// Smoothed (lon, lat) [deg] and ellipsoidal height [m] for the track, and their times [s].
    pub lonlat: Vec<(f64, f64, f64)>,
    pub t_sm: Vec<f64>,
    t0: Option<f64>,
}

fn ne(o: &Geodetic, p: &Geodetic) -> (f64, f64) {
    let d = p.ned_from(o);
    (d.y, d.x)
}

impl Trace {
    pub fn push_forward(&mut self, s: &Solution, err_h: Option<f64>) {
        if s.t_s < self.next_f {
            return;
        }
        self.next_f = s.t_s + 1.0;
        let t0 = *self.t0.get_or_insert(s.t_s);
        let o = *self.origin.get_or_insert(s.pos);
        self.ne_fwd.push(ne(&o, &s.pos));
        self.sig_fwd
            .push((s.t_s - t0, s.std_pos_ned_m.x.hypot(s.std_pos_ned_m.y)));
        if let Some(e) = err_h {
            self.err_fwd.push((s.t_s - t0, e));
        }
    }

    pub fn push_smoothed(
        &mut self,
        s: &Solution,
        reference: Option<&Geodetic>,
        err_h: Option<f64>,
    ) {
        if s.t_s < self.next_s {
            return;
        }
        self.next_s = s.t_s + 1.0;
        let t0 = *self.t0.get_or_insert(s.t_s);
        let o = *self.origin.get_or_insert(s.pos);
        self.ne_sm.push(ne(&o, &s.pos));
        if let Some(r) = reference {
            self.ne_ref.push(ne(&o, r));
        }
        self.sig_sm
            .push((s.t_s - t0, s.std_pos_ned_m.x.hypot(s.std_pos_ned_m.y)));
        if let Some(e) = err_h {
            self.err_sm.push((s.t_s - t0, e));
        }
        self.lonlat.push((
            s.pos.lon_rad.to_degrees(),
            s.pos.lat_rad.to_degrees(),
            s.pos.alt_m,
        ));
        self.t_sm.push(s.t_s);
    }
}

/// The smoothed track as a GeoJSON LineString (RFC 7946: lon, lat [deg], height [m]), one point per
/// second, with the outage windows as a property.
pub fn geojson(tr: &Trace, windows: &[(f64, f64)]) -> String {
    let coords: Vec<String> = tr
        .lonlat
        .iter()
        .map(|(lon, lat, h)| format!("[{lon:.9},{lat:.9},{h:.3}]"))
        .collect();
    let w: Vec<String> = windows
        .iter()
        .map(|(a, b)| format!("[{a:.3},{b:.3}]"))
        .collect();
    format!(
        "{{\"type\":\"FeatureCollection\",\"features\":[{{\"type\":\"Feature\",\"properties\":{{\"name\":\"navfuse post: smoothed trajectory\",\"gnss_outages_s\":[{}]}},\"geometry\":{{\"type\":\"LineString\",\"coordinates\":[{}]}}}}]}}\n",
        w.join(","),
        coords.join(",")
    )
}

/// The smoothed track as KML 2.2 (Google Earth, QGIS and most survey viewers read it): the whole
/// track as one LineString and each GNSS outage's stretch as its own red LineString, one point per
/// second. Heights are WGS84 ellipsoidal; KML's `absolute` means above mean sea level, so the lines
/// are `clampToGround` (the heights stay in the coordinates for tools that read them as they are).
pub fn kml(tr: &Trace, windows: &[(f64, f64)]) -> String {
    let coords = |pts: &mut dyn Iterator<Item = &(f64, f64, f64)>| -> String {
        pts.map(|(lon, lat, h)| format!("{lon:.9},{lat:.9},{h:.3}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let line = |name: &str, style: &str, c: String| {
        format!(
            "<Placemark><name>{name}</name><styleUrl>#{style}</styleUrl><LineString><tessellate>1</tessellate><altitudeMode>clampToGround</altitudeMode><coordinates>{c}</coordinates></LineString></Placemark>\n"
        )
    };
    let mut k = String::from(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<kml xmlns=\"http://www.opengis.net/kml/2.2\"><Document><name>navfuse post: smoothed trajectory</name>\n<Style id=\"track\"><LineStyle><color>ffff7f00</color><width>2</width></LineStyle></Style>\n<Style id=\"outage\"><LineStyle><color>ff0000ff</color><width>4</width></LineStyle></Style>\n",
    );
    k.push_str(&line(
        "smoothed trajectory",
        "track",
        coords(&mut tr.lonlat.iter()),
    ));
    for (a, b) in windows {
        let mut inside = tr
            .lonlat
            .iter()
            .zip(&tr.t_sm)
            .filter(|(_, t)| **t >= *a && **t <= *b)
            .map(|(p, _)| p);
        let c = coords(&mut inside);
        if !c.is_empty() {
            k.push_str(&line(&format!("GNSS outage {a:.3}–{b:.3} s"), "outage", c));
        }
    }
    k.push_str("</Document></kml>\n");
    k
}

pub fn html(dir: &Path, tr: &Trace, summary: &str, windows: &[(f64, f64)]) -> anyhow::Result<()> {
    let mut h = String::new();
    h.push_str("<!doctype html><html><head><meta charset=\"utf-8\"><title>navfuse post</title><style>body{font-family:sans-serif;max-width:960px;margin:auto}pre{background:#f4f4f4;padding:8px;overflow:auto}</style></head><body><h1>navfuse post</h1>");
    let _ = write!(
        h,
        "<pre>{}</pre>",
        summary.replace('&', "&amp;").replace('<', "&lt;")
    );
    let mut map: Vec<(&str, &[(f64, f64)])> =
        vec![("forward", &tr.ne_fwd), ("smoothed", &tr.ne_sm)];
    if !tr.ne_ref.is_empty() {
        map.push(("reference", &tr.ne_ref));
    }
    if let Ok(svg) = xy_svg(
        "track (east / north from the start)",
        "east [m]",
        "north [m]",
        &map,
        None,
    ) {
        h.push_str(&svg);
    }
    if let Ok(svg) = xy_svg(
        "horizontal σ",
        "time from the start [s]",
        "σ [m]",
        &[("forward", &tr.sig_fwd), ("smoothed", &tr.sig_sm)],
        None,
    ) {
        h.push_str(&svg);
    }
    if !tr.err_sm.is_empty() {
        if let Ok(svg) = xy_svg(
            "horizontal error against the reference (1 s samples)",
            "time from the start [s]",
            "error [m]",
            &[("forward", &tr.err_fwd), ("smoothed", &tr.err_sm)],
            None,
        ) {
            h.push_str(&svg);
        }
    }
    if !windows.is_empty() {
        h.push_str("<h2>GNSS outages</h2><ul>");
        for (a, b) in windows {
            let _ = write!(h, "<li>{a:.3} – {b:.3} s</li>");
        }
        h.push_str("</ul>");
    }
    h.push_str("</body></html>\n");
    std::fs::write(dir.join("report.html"), h)?;
    Ok(())
}
