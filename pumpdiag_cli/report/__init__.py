"""What a run shows: tidy tables and their Markdown (:mod:`.tables`), figures (:mod:`.plots`),
REPORT.md (:mod:`.report_md`), the prognosis and comparison summaries, and the paper's own
numbers (:mod:`.paper`). Pure: results in, DataFrames, text and figures out; nothing saved."""
