# An example GitHub Actions workflow: a sample-rate sweep of the MK robot as a CI gate.
#
# Copy it to .github/workflows/sweep.yml.  `cosim sweep` exits 1 when a --fail-if gate fails (the
# job fails with it), writes one JUnit test case per point, and appends its Markdown summary (table
# of points, failures first) to the job's summary page itself ($GITHUB_STEP_SUMMARY); the figures it
# links are in the uploaded artifact.
name: sweep

on:
  push:
  pull_request:

permissions:
  contents: read
  checks: write  # the JUnit report action publishes a check run

jobs:
  sweep:
    runs-on: ubuntu-latest
    timeout-minutes: 30
    steps:
      - uses: actions/checkout@v4

      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"

      # `pip install .` is enough for grids and random draws; extras: '.[sensitivity]' (SALib: --method
      # sobol, morris), '.[cluster]' (Dask: --scheduler), '.[parquet]' (points.parquet), '.[sweep]' (all three).
      - name: Install mk-cosim
        run: pip install .

      - name: Sweep the controller's period
        run: >-
          cosim sweep
          --grid controller.Ts=0.005,0.01,0.02
          --fail-if 'error_rms_window>0.01'
          --window 10:24
          --junit sweep-junit.xml
          --out sweep

      # both steps also run when the gate failed the sweep step
      - name: Publish the JUnit report
        if: ${{ !cancelled() }}
        uses: mikepenz/action-junit-report@v5
        with:
          report_paths: sweep-junit.xml
          check_name: cosim sweep
          include_passed: true

      - name: Keep the table, the summary and the figures
        if: ${{ !cancelled() }}
        uses: actions/upload-artifact@v4
        with:
          name: sweep
          path: |
            sweep/
            sweep-junit.xml
