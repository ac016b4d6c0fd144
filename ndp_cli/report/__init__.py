"""``ndp report``: RMSE reports (HTML, Markdown, JSON, figures) from fly, train and diagnose outputs."""
