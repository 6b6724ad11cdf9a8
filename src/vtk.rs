//! VTK XML PolyData (.vtp) snapshots for ParaView: one point per sphere with its id,
//! diameter (m), velocity (m/s) and spin (rad/s). Open in ParaView and apply a Glyph
//! filter (sphere, scale by `diameter`).

use crate::engine::Particles;
use crate::error::Result;
use std::fmt::Write;
use std::path::Path;

/// Writes the spheres of `p` at time `time` (s) to `path` atomically.
pub fn write_vtp(path: &Path, p: &Particles, time: f64) -> Result<()> {
    let n = p.len();
    let mut s = String::with_capacity(200 * n + 1024);
    let _ = writeln!(s, "<?xml version=\"1.0\"?>\n<VTKFile type=\"PolyData\" version=\"0.1\" byte_order=\"LittleEndian\">\n<PolyData>");
    let _ = writeln!(s, "<FieldData><DataArray type=\"Float64\" Name=\"TimeValue\" NumberOfTuples=\"1\" format=\"ascii\">{time}</DataArray></FieldData>");
    let _ = writeln!(s, "<Piece NumberOfPoints=\"{n}\" NumberOfVerts=\"{n}\">");
    let vec_array = |s: &mut String, name: &str, v: &[[f64; 3]]| {
        let _ = writeln!(s, "<DataArray type=\"Float64\" Name=\"{name}\" NumberOfComponents=\"3\" format=\"ascii\">");
        for x in v {
            let _ = writeln!(s, "{} {} {}", x[0], x[1], x[2]);
        }
        s.push_str("</DataArray>\n");
    };
    s.push_str("<Points>\n");
    vec_array(&mut s, "position", &p.position);
    s.push_str("</Points>\n<PointData Scalars=\"diameter\" Vectors=\"velocity\">\n");
    let _ = writeln!(
        s,
        "<DataArray type=\"UInt32\" Name=\"id\" format=\"ascii\">"
    );
    for id in &p.id {
        let _ = write!(s, "{id} ");
    }
    s.push_str("\n</DataArray>\n<DataArray type=\"Float64\" Name=\"diameter\" format=\"ascii\">\n");
    for r in &p.radius {
        let _ = write!(s, "{} ", 2.0 * r);
    }
    s.push_str("\n</DataArray>\n");
    vec_array(&mut s, "velocity", &p.velocity);
    vec_array(&mut s, "spin", &p.spin);
    s.push_str("</PointData>\n<Verts>\n<DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">\n");
    for k in 0..n {
        let _ = write!(s, "{k} ");
    }
    s.push_str("\n</DataArray>\n<DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">\n");
    for k in 1..=n {
        let _ = write!(s, "{k} ");
    }
    s.push_str("\n</DataArray>\n</Verts>\n</Piece>\n</PolyData>\n</VTKFile>\n");
    crate::io::write_atomic(path, s.as_bytes())
}
