# Work-pool deployments of the pi2vec pipeline (an alternative to `pi2vec serve`).
# From the repository root, with PREFECT_API_URL pointing at your server:
#   .venv/bin/prefect work-pool create pi2vec --type process
#   .venv/bin/prefect --no-prompt deploy --all --prefect-file deploy/prefect.yaml
#   .venv/bin/prefect worker start --pool pi2vec
# Edit the store / config paths below: every worker must be able to read and write the store.
name: pi2vec
prefect-version: 3.9.4

pull:
  - prefect.deployments.steps.set_working_directory:
      directory: "{{ $PI2VEC_REPO }}"

deployments:
  - name: rerank
    entrypoint: flows/pipeline.py:pipeline
    description: Re-rank the store (incremental) every hour.
    parameters:
      config_path: configs/quickstart.toml
      store: pi2vec-store
      reports_root: reports
    schedules:
      - interval: 3600
    work_pool:
      name: pi2vec

  - name: on-checkpoint
    entrypoint: deploy/serve.py:on_checkpoint
    description: Run the branch of a checkpoint announced by `pi2vec watch` and re-rank.
    parameters:
      config_path: configs/quickstart.toml
      store: pi2vec-store
      reports_root: reports
    triggers:
      - type: event
        enabled: true
        expect:
          - pi2vec.checkpoint.landed
        match:
          prefect.resource.id: pi2vec.checkpoint.*
        parameters:
          checkpoint: "{{ event.resource['pi2vec.checkpoint.path'] }}"
          config_path: configs/quickstart.toml
          store: pi2vec-store
          reports_root: reports
    work_pool:
      name: pi2vec
