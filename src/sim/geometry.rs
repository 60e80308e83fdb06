//! Planar polygons: rigid transforms, areas and convex clipping, enough to compute PushT's
//! goal coverage exactly (both T shapes are unions of two disjoint convex rectangles).

pub type Point = [f64; 2];

/// `points` rotated by `angle` about the origin, then moved by `offset`.
pub fn transform(points: &[Point], offset: Point, angle: f64) -> Vec<Point> {
    let (s, c) = angle.sin_cos();
    points
        .iter()
        .map(|p| {
            [
                c * p[0] - s * p[1] + offset[0],
                s * p[0] + c * p[1] + offset[1],
            ]
        })
        .collect()
}

/// Signed area (positive for counter-clockwise corners in a y-up frame).
pub fn signed_area(poly: &[Point]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f64>()
        / 2.0
}

pub fn area(poly: &[Point]) -> f64 {
    signed_area(poly).abs()
}

/// The part of `subject` inside the convex polygon `clip` (Sutherland-Hodgman).
pub fn clip_convex(subject: &[Point], clip: &[Point]) -> Vec<Point> {
    let orientation = signed_area(clip).signum();
    let inside = |p: Point, a: Point, b: Point| {
        orientation * ((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])) >= 0.0
    };
    let cross_point = |p: Point, q: Point, a: Point, b: Point| {
        let (d1, d2) = ([q[0] - p[0], q[1] - p[1]], [b[0] - a[0], b[1] - a[1]]);
        let denom = d1[0] * d2[1] - d1[1] * d2[0];
        if denom.abs() < 1e-12 {
            return p;
        }
        let t = ((a[0] - p[0]) * d2[1] - (a[1] - p[1]) * d2[0]) / denom;
        [p[0] + t * d1[0], p[1] + t * d1[1]]
    };
    let mut output = subject.to_vec();
    for i in 0..clip.len() {
        let (a, b) = (clip[i], clip[(i + 1) % clip.len()]);
        let input = std::mem::take(&mut output);
        for j in 0..input.len() {
            let (p, q) = (input[j], input[(j + 1) % input.len()]);
            match (inside(p, a, b), inside(q, a, b)) {
                (true, true) => output.push(q),
                (true, false) => output.push(cross_point(p, q, a, b)),
                (false, true) => {
                    output.push(cross_point(p, q, a, b));
                    output.push(q);
                }
                (false, false) => {}
            }
        }
        if output.is_empty() {
            break;
        }
    }
    output
}

/// Area of the intersection of two shapes, each a union of disjoint convex parts.
pub fn intersection_area(a: &[Vec<Point>], b: &[Vec<Point>]) -> f64 {
    a.iter()
        .flat_map(|pa| b.iter().map(move |pb| area(&clip_convex(pa, pb))))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(x: f64, y: f64, s: f64) -> Vec<Point> {
        vec![[x, y], [x + s, y], [x + s, y + s], [x, y + s]]
    }

    #[test]
    fn clipping_squares_gives_the_overlap() {
        assert!(
            (area(&clip_convex(&square(0.0, 0.0, 2.0), &square(1.0, 1.0, 2.0))) - 1.0).abs()
                < 1e-12
        );
        assert_eq!(
            area(&clip_convex(&square(0.0, 0.0, 1.0), &square(3.0, 3.0, 1.0))),
            0.0
        );
        // Clockwise clip polygons work too.
        let mut cw = square(0.5, 0.0, 1.0);
        cw.reverse();
        assert!((area(&clip_convex(&square(0.0, 0.0, 1.0), &cw)) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn rotated_square_overlap_is_exact() {
        // A unit square rotated 45 degrees about its centre over itself: the regular octagon,
        // area 2(sqrt 2 - 1).
        let sq = square(-0.5, -0.5, 1.0);
        let rot = transform(&sq, [0.0, 0.0], std::f64::consts::FRAC_PI_4);
        let expected = 2.0 * (2f64.sqrt() - 1.0);
        assert!((area(&clip_convex(&sq, &rot)) - expected).abs() < 1e-12);
    }
}
