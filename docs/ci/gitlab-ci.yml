# An example GitLab CI job: a sample-rate sweep of the MK robot as a CI gate.
#
# Copy it into .gitlab-ci.yml.  `cosim sweep` exits 1 when a --fail-if gate fails (the job fails with
# it: GitLab's test report alone never fails a job), and writes one JUnit test case per point, which
# GitLab shows in the pipeline's Tests tab and in merge requests.  The Markdown summary and the
# figures are in the output folder, kept as artifacts.
sweep:
  image: python:3.11
  stage: test
  timeout: 30 minutes
  script:
    # `pip install .` is enough for grids and random draws; extras: '.[sensitivity]' (SALib: --method
    # sobol, morris), '.[cluster]' (Dask: --scheduler), '.[parquet]' (points.parquet), '.[sweep]' (all three).
    - pip install .
    - cosim sweep --grid controller.Ts=0.005,0.01,0.02 --fail-if 'error_rms_window>0.01' --window 10:24 --junit sweep-junit.xml --out sweep
  artifacts:
    when: always  # also when the gate failed the job
    expire_in: 30 days
    paths:
      - sweep/
      - sweep-junit.xml
    reports:
      junit: sweep-junit.xml
