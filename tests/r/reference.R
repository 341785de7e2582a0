# Reference values from R for tests/test_analysis_r.py (R itself is not needed at test time).
#
# For every measure of every long-format CSV in tests/data/*_measures.csv: average the rows of
# each participant x condition (NA rows dropped), keep the conditions with any value and the
# participants with a value in all of them (complete.cases), then friedman.test on that matrix,
# pairwise.wilcox.test(paired = TRUE, p.adjust.method = "bonferroni") and, per pair,
# wilcox.test(a, b, paired = TRUE) for V. Conditions, measures and participants keep their order
# of first appearance in the file (R factors would sort them; the order does not change any
# p-value, only which side of V is reported).
#
# Run from the repository root:  Rscript tests/r/reference.R > tests/r/reference_output.csv
options(digits = 15, warn = -1)
files <- sort(Sys.glob("tests/data/*_measures.csv"))
fmt <- function(x) if (is.na(x)) "NA" else sprintf("%.15g", x)
cat("file,measure,kind,a,b,n,statistic,df,p,p_bonferroni,method\n")
for (f in files) {
  d <- read.csv(f, colClasses = c("character", "character", "character", "numeric"),
                check.names = FALSE, na.strings = c("", "NA"))
  d <- d[!is.na(d$value) & !is.na(d$condition), ]  # empty condition: once per participant
  for (m in unique(d$measure)) {
    dm <- d[d$measure == m, ]
    conds <- unique(dm$condition)
    parts <- unique(dm$participant)
    cell <- aggregate(value ~ participant + condition, data = dm, FUN = mean)
    mat <- matrix(NA_real_, nrow = length(parts), ncol = length(conds),
                  dimnames = list(parts, conds))
    for (r in seq_len(nrow(cell))) mat[cell$participant[r], cell$condition[r]] <- cell$value[r]
    mat <- mat[complete.cases(mat), , drop = FALSE]
    n <- nrow(mat)
    k <- ncol(mat)
    if (n < 1 || k < 2) next
    ft <- tryCatch(friedman.test(mat), error = function(e) {
      message(f, " ", m, ": ", conditionMessage(e))
      NULL
    })
    if (is.null(ft)) next
    cat(sprintf("%s,%s,friedman,,,%d,%s,%s,%s,,%s\n", basename(f), m, n, fmt(ft$statistic),
                fmt(ft$parameter), fmt(ft$p.value), "chisq"))
    x <- c(mat)
    g <- factor(rep(conds, each = n), levels = conds)
    pw <- pairwise.wilcox.test(x, g, paired = TRUE, p.adjust.method = "bonferroni")$p.value
    for (i in 1:(k - 1)) for (j in (i + 1):k) {
      wt <- wilcox.test(mat[, i], mat[, j], paired = TRUE)
      dd <- mat[, i] - mat[, j]
      cat(sprintf("%s,%s,posthoc,%s,%s,%d,%s,,%s,%s,%s\n", basename(f), m, conds[i], conds[j],
                  sum(dd != 0), fmt(wt$statistic), fmt(wt$p.value), fmt(pw[conds[j], conds[i]]),
                  if (grepl("exact", wt$method)) "exact" else "normal"))
    }
  }
}
