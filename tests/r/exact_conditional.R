# Reference values for `socnav analyze --exact` (tests/test_analysis_r.py): the exact
# conditional signed-rank p of coin::wilcoxsign_test(distribution = "exact",
# zero.method = "Wilcoxon"), two-sided, for every pair of every measure of the fixtures, on the
# same complete-case matrices as tests/r/reference.R. Needs Debian's r-cran-coin.
#
# Run from the repository root:
#   Rscript tests/r/exact_conditional.R > tests/r/exact_conditional_output.csv
suppressPackageStartupMessages(library(coin))
options(warn = -1)
files <- sort(Sys.glob("tests/data/*_measures.csv"))
fmt <- function(x) if (is.na(x)) "NA" else sprintf("%.15g", x)
cat("file,measure,a,b,p_exact\n")
for (f in files) {
  d <- read.csv(f, colClasses = c("character", "character", "character", "numeric"),
                check.names = FALSE, na.strings = c("", "NA"))
  d <- d[!is.na(d$value) & !is.na(d$condition), ]
  for (m in unique(d$measure)) {
    dm <- d[d$measure == m, ]
    conds <- unique(dm$condition)
    parts <- unique(dm$participant)
    cell <- aggregate(value ~ participant + condition, data = dm, FUN = mean)
    mat <- matrix(NA_real_, nrow = length(parts), ncol = length(conds),
                  dimnames = list(parts, conds))
    for (r in seq_len(nrow(cell))) mat[cell$participant[r], cell$condition[r]] <- cell$value[r]
    mat <- mat[complete.cases(mat), , drop = FALSE]
    if (nrow(mat) < 1 || ncol(mat) < 2) next
    for (i in 1:(ncol(mat) - 1)) for (j in (i + 1):ncol(mat)) {
      a <- mat[, i]
      b <- mat[, j]
      if (all(a == b)) next  # no non-zero difference: no test
      p <- pvalue(wilcoxsign_test(a ~ b, distribution = "exact", zero.method = "Wilcoxon"))
      cat(sprintf("%s,%s,%s,%s,%s\n", basename(f), m, conds[i], conds[j], fmt(as.numeric(p))))
    }
  }
}
