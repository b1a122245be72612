"""``exicl demo``: make every env and run one seeded episode with a scripted policy."""

from __future__ import annotations

import typer

from exicl_algos.cli.checks import MAX_SEED


def demo(
    seed: int = typer.Option(0, min=0, max=MAX_SEED, help="reset seed of every episode"),
    env_id: list[str] = typer.Option(None, "--env", help="only these ids (repeatable); default all"),
) -> None:
    """Run one scripted episode per env and print reward, cost and feasible reward."""
    import gymnasium

    import exicl_envs
    from exicl_algos.rollout import run_episode
    from exicl_envs.scripted import demo_policy

    ids = env_id or list(exicl_envs.ENV_IDS)
    for i in ids:
        try:
            exicl_envs.get_entry(i)
        except KeyError as err:
            raise typer.BadParameter(str(err.args[0]), param_hint="--env") from None
    width = max(len(i) for i in ids)
    typer.echo(f"{'env':<{width}}  {'policy':<22} {'steps':>5} {'reward':>9} {'cost':>6} {'feasible':>9}")
    for i in ids:
        env = gymnasium.make(i)
        policy = demo_policy(i, env.action_space.shape[0], seed=seed)
        m = run_episode(env, policy, seed=seed)
        env.close()
        typer.echo(
            f"{i:<{width}}  {type(policy).__name__:<22} {m.length:>5} {m.reward:>9.2f} "
            f"{m.cost:>6.0f} {m.feasible_reward:>9.2f}"
        )
