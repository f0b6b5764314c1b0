//! k nearest neighbours in Euclidean space, for asking what inferred masks know
//! (appendix A.5, B.3): a label predicted by a vote of a point's nearest *other* points,
//! and top-k retrieval (is the nearest neighbour in one space among the k nearest in
//! another?).
//!
//! Points are rows of a row-major `n × dim` array of `f64` ([`Points`]). A query is one of
//! the points; its neighbours come from a set of candidate points (any subset, the query
//! itself always left out).
//!
//! ## Ties, stated once
//! - **Distance**: candidates are ordered by squared Euclidean distance, summed in `f64`
//!   over the dimensions in order, and equal distances by the lower point index. So the
//!   neighbour list of a query is unique.
//! - **Vote**: the class with the most votes among the `k` neighbours wins; between
//!   classes with equally many votes, the one whose first member comes earliest in the
//!   neighbour list (the nearest) wins.
//!
//! ## Determinism
//! Each query's neighbours are computed by one thread, in a fixed order; queries run in
//! parallel with the `parallel` feature (on the current rayon pool) and are returned in
//! query order, so every result is the same for any number of threads.
//!
//! ```
//! use smcd_sim::knn::{Points, nearest, vote};
//!
//! # fn main() -> smcd_core::Result<()> {
//! // Four points on a line; labels 0, 0, 1, 1.
//! let data = [0.0, 1.0, 5.0, 6.0];
//! let points = Points::new(&data, 1)?;
//! let all = [0, 1, 2, 3];
//! let near = nearest(&points, 1, &all, 2)?;
//! assert_eq!(near, [0, 2]); // 0 at distance 1, then 2 at distance 4
//! assert_eq!(vote(&[0, 0, 1, 1], &near)?, 0); // one vote each: the nearer wins
//! # Ok(()) }
//! ```

use smcd_core::{Error, Result};

/// `n` points of dimension `dim`, row-major, borrowed.
#[derive(Debug, Clone, Copy)]
pub struct Points<'a> {
    data: &'a [f64],
    dim: usize,
}

impl<'a> Points<'a> {
    /// Points from a row-major `n × dim` array.
    ///
    /// # Errors
    /// `dim == 0`, a length that is not a multiple of `dim`, or a non-finite value.
    pub fn new(data: &'a [f64], dim: usize) -> Result<Self> {
        if dim == 0 {
            return Err(Error::InvalidArgument {
                name: "dim",
                reason: "must be at least 1".into(),
            });
        }
        if !data.len().is_multiple_of(dim) {
            return Err(Error::ShapeMismatch {
                what: "points length (a multiple of dim)".into(),
                expected: format!("n * {dim}"),
                got: data.len().to_string(),
            });
        }
        if let Some(index) = data.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                what: "points",
                index,
                value: data[index],
            });
        }
        Ok(Points { data, dim })
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.data.len() / self.dim
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Dimension of a point.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Point `i`.
    ///
    /// # Panics
    /// If `i >= len()`.
    pub fn row(&self, i: usize) -> &'a [f64] {
        &self.data[i * self.dim..(i + 1) * self.dim]
    }

    /// Squared Euclidean distance between points `i` and `j`, summed in dimension order.
    pub fn squared_distance(&self, i: usize, j: usize) -> f64 {
        self.row(i)
            .iter()
            .zip(self.row(j))
            .map(|(a, b)| (a - b) * (a - b))
            .sum()
    }

    fn check_index(&self, what: &'static str, i: usize) -> Result<()> {
        if i < self.len() {
            Ok(())
        } else {
            Err(Error::InvalidArgument {
                name: what,
                reason: format!("index {i} out of range for {} points", self.len()),
            })
        }
    }
}

/// The `k` candidates nearest to point `query` (the query itself left out), nearest first
/// (ties in the module docs). Fewer than `k` if there are fewer other candidates.
///
/// # Errors
/// A query or candidate index out of range.
pub fn nearest(
    points: &Points<'_>,
    query: usize,
    candidates: &[usize],
    k: usize,
) -> Result<Vec<usize>> {
    points.check_index("query", query)?;
    let mut scored = Vec::with_capacity(candidates.len());
    for &c in candidates {
        points.check_index("candidates", c)?;
        if c != query {
            scored.push((points.squared_distance(query, c), c));
        }
    }
    let order = |a: &(f64, usize), b: &(f64, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    let k = k.min(scored.len());
    if k == 0 {
        return Ok(Vec::new());
    }
    if k < scored.len() {
        scored.select_nth_unstable_by(k - 1, order);
        scored.truncate(k);
    }
    scored.sort_unstable_by(order);
    Ok(scored.into_iter().map(|(_, c)| c).collect())
}

/// [`nearest`] for every query, in query order (queries in parallel with the `parallel`
/// feature; the result does not depend on the thread count).
///
/// # Errors
/// A query or candidate index out of range.
pub fn nearest_all(
    points: &Points<'_>,
    queries: &[usize],
    candidates: &[usize],
    k: usize,
) -> Result<Vec<Vec<usize>>> {
    let one = |&q: &usize| nearest(points, q, candidates, k);
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        queries.par_iter().map(one).collect()
    }
    #[cfg(not(feature = "parallel"))]
    {
        queries.iter().map(one).collect()
    }
}

/// The class voted for by `neighbours` (point indices into `labels`, nearest first): the
/// most frequent label, ties to the class met first in the list.
///
/// # Errors
/// No neighbours, or a neighbour index out of range of `labels`.
pub fn vote(labels: &[u32], neighbours: &[usize]) -> Result<u32> {
    if neighbours.is_empty() {
        return Err(Error::InvalidArgument {
            name: "neighbours",
            reason: "a vote needs at least one neighbour".into(),
        });
    }
    // (label, votes) in order of first appearance; k is small, so a linear scan.
    let mut tally: Vec<(u32, usize)> = Vec::with_capacity(neighbours.len());
    for &n in neighbours {
        let label = *labels.get(n).ok_or_else(|| Error::InvalidArgument {
            name: "neighbours",
            reason: format!("index {n} out of range for {} labels", labels.len()),
        })?;
        match tally.iter_mut().find(|(l, _)| *l == label) {
            Some((_, v)) => *v += 1,
            None => tally.push((label, 1)),
        }
    }
    // The first of the maximal counts: max_by_key would return the last.
    let mut best = tally[0];
    for &t in &tally[1..] {
        if t.1 > best.1 {
            best = t;
        }
    }
    Ok(best.0)
}

/// Top-k retrieval across two spaces over the same points (appendix A.5): for each query,
/// whether its nearest candidate in `reference` space (e.g. link lengths) is among its
/// `k` nearest candidates in `search` space (e.g. masks), for every `k` in `ks`.
///
/// Returns the fraction of queries with a hit, one per entry of `ks` (in its order). The
/// chance level of a random ranking is `k / (c - 1)` with `c` candidates (the query among
/// them). Ties as in the module docs.
///
/// # Errors
/// The spaces hold different numbers of points, no queries, an empty `ks` or a `k` of 0,
/// a query with no other candidate, or an index out of range.
pub fn top_k_accuracy(
    search: &Points<'_>,
    reference: &Points<'_>,
    queries: &[usize],
    candidates: &[usize],
    ks: &[usize],
) -> Result<Vec<f64>> {
    if search.len() != reference.len() {
        return Err(Error::ShapeMismatch {
            what: "points in the search and reference spaces".into(),
            expected: reference.len().to_string(),
            got: search.len().to_string(),
        });
    }
    if queries.is_empty() {
        return Err(Error::InvalidArgument {
            name: "queries",
            reason: "needs at least one query".into(),
        });
    }
    if ks.is_empty() || ks.contains(&0) {
        return Err(Error::InvalidArgument {
            name: "ks",
            reason: "needs at least one entry, each >= 1".into(),
        });
    }
    let k_max = ks.iter().copied().max().unwrap_or(1);
    let target = nearest_all(reference, queries, candidates, 1)?;
    let ranked = nearest_all(search, queries, candidates, k_max)?;
    // Rank of the reference neighbour in the search list (k_max if beyond it).
    let mut ranks = Vec::with_capacity(queries.len());
    for (q, (t, r)) in queries.iter().zip(target.iter().zip(&ranked)) {
        let &t = t.first().ok_or_else(|| Error::InvalidArgument {
            name: "candidates",
            reason: format!("query {q} has no other candidate"),
        })?;
        ranks.push(r.iter().position(|&c| c == t).unwrap_or(k_max));
    }
    let n = queries.len() as f64;
    Ok(ks
        .iter()
        .map(|&k| ranks.iter().filter(|&&r| r < k).count() as f64 / n)
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ties_go_to_the_lower_index_and_the_nearer_class() {
        // Points 1 and 3 are both at distance 1 from point 2.
        let data = [0.0, 1.0, 2.0, 3.0];
        let p = Points::new(&data, 1).unwrap();
        assert_eq!(nearest(&p, 2, &[3, 1, 0, 2], 3).unwrap(), [1, 3, 0]);
        // Two votes each for 7 and 9: 9 appears first.
        assert_eq!(vote(&[7, 9, 7, 9], &[1, 0, 2, 3]).unwrap(), 9);
        assert_eq!(vote(&[7, 9, 7, 9], &[0, 1, 3, 2]).unwrap(), 7);
        // A strict majority beats an earlier class.
        assert_eq!(vote(&[7, 9, 9], &[0, 1, 2]).unwrap(), 9);
    }

    #[test]
    fn bad_input_is_an_error() {
        let data = [0.0, 1.0, 2.0];
        assert!(Points::new(&data, 2).is_err());
        assert!(Points::new(&data, 0).is_err());
        assert!(Points::new(&[0.0, f64::NAN], 1).is_err());
        let p = Points::new(&data, 1).unwrap();
        assert!(nearest(&p, 3, &[0, 1], 1).is_err());
        assert!(nearest(&p, 0, &[0, 5], 1).is_err());
        assert!(vote(&[0, 1], &[]).is_err());
        assert!(vote(&[0, 1], &[2]).is_err());
        assert!(top_k_accuracy(&p, &p, &[0], &[0], &[1]).is_err());
        assert!(top_k_accuracy(&p, &p, &[0], &[0, 1, 2], &[0]).is_err());
    }
}
