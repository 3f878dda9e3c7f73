app_name: otm
header: |
  ${hydra.help.app_name} ${hydra.job.name}: optimal transport and filtering on Riemannian manifolds.
  Usage: otm ${hydra.job.name} [group=option ...] [key=value ...] [-m for sweeps]
footer: |
  Examples:
    otm train manifold=so3
    otm train distribution=s1_mixture optimizer.iterations=2000 seed=1
    otm train -m optimizer.lr=1e-3,3e-4 seed=0,1,2
    otm train --cfg job            # print the composed config
    otm train resume=outputs/2026-12-14/10-00-00
  Outputs go to outputs/YYYY-MM-DD/HH-MM-SS/ (hydra.run.dir=... to change).
template: |
  ${hydra.help.header}
  == Configuration groups ==
  Compose your configuration from those groups (group=option)

  $APP_CONFIG_GROUPS

  == Config ==
  Override anything in the config (foo.bar=value)

  $CONFIG

  ${hydra.help.footer}
