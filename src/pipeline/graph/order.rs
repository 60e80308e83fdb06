//! Orders of the stage graph's edges (child -> parents, each with the spec position that
//! made it): a cycle, if any, and a topological order that keeps the YAML's.

use crate::pipeline::spec::Pos;

/// A cycle in `edges` (child -> parents), as a path of nodes, if there is one.
pub(super) fn find_cycle(edges: &[Vec<(usize, Pos)>]) -> Option<Vec<usize>> {
    #[derive(Clone, Copy, PartialEq)]
    enum Mark {
        New,
        Open,
        Done,
    }
    fn visit(
        n: usize,
        edges: &[Vec<(usize, Pos)>],
        marks: &mut [Mark],
        path: &mut Vec<usize>,
    ) -> Option<Vec<usize>> {
        marks[n] = Mark::Open;
        path.push(n);
        for &(p, _) in &edges[n] {
            match marks[p] {
                Mark::Open => {
                    let start = path.iter().position(|&x| x == p).unwrap_or(0);
                    // Report in data-flow order: producer first.
                    let mut cycle = path[start..].to_vec();
                    cycle.reverse();
                    // Start at the stage written first, so the report is stable.
                    let first = (0..cycle.len()).min_by_key(|&i| cycle[i]).unwrap_or(0);
                    cycle.rotate_left(first);
                    return Some(cycle);
                }
                Mark::New => {
                    if let Some(c) = visit(p, edges, marks, path) {
                        return Some(c);
                    }
                }
                Mark::Done => {}
            }
        }
        path.pop();
        marks[n] = Mark::Done;
        None
    }
    let mut marks = vec![Mark::New; edges.len()];
    for n in 0..edges.len() {
        if marks[n] == Mark::New
            && let Some(c) = visit(n, edges, &mut marks, &mut Vec::new())
        {
            return Some(c);
        }
    }
    None
}

/// A topological order (parents first) that keeps the YAML order where it can.
pub(super) fn topo_order(edges: &[Vec<(usize, Pos)>]) -> Vec<usize> {
    let mut done = vec![false; edges.len()];
    let mut order = Vec::with_capacity(edges.len());
    fn visit(n: usize, edges: &[Vec<(usize, Pos)>], done: &mut [bool], order: &mut Vec<usize>) {
        if done[n] {
            return;
        }
        done[n] = true;
        for &(p, _) in &edges[n] {
            visit(p, edges, done, order);
        }
        order.push(n);
    }
    for n in 0..edges.len() {
        visit(n, edges, &mut done, &mut order);
    }
    order
}
