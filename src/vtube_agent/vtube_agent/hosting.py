"""Several agents hosted by one process, stepped together (no ROS).

Room: layer 1 logic behind the agent container node (``vtube-agent-container``) and the
batch simulator's real-loop agents. An :class:`AgentGroup` holds the
:class:`~vtube_agent.agent_core.AgentCore` of every agent a process hosts and gives them:

* **one tracker** of every pose in the frames (one per distinct tracker setting, in
  practice one), fed once per frame instead of once per agent; each agent picks its
  neighbours from it at each step (``AgentCore.neighbour_mask``);
* **one law, flight and guard** for the agents that fly the same tube (its ``laws``, each
  core's ``shared``; no process-global cache), built once for the host;
* **one step** (:func:`~vtube_agent.agent_core.step_cores`): each agent's failsafes, then
  one law call and one guard call with a row per agent that flies, each row seeing only
  its own neighbours.

Each agent keeps its own own-model, failsafes, gates, notes and Step. A group of one is what
``vtube-agent`` runs: an agent hosted with others gets exactly the commands it gets alone,
fed the same inputs (``test/test_hosting.py``).
"""

from __future__ import annotations

from vtube_agent.agent_core import AgentCore, Step, observe_frame, observe_keyed, step_cores


class AgentGroup:
    """The agents of one host.

    Args:
        cores: Their cores, each with its own (still empty) tracker; agents with the same
            tracker settings are given one shared tracker.

    Raises:
        ValueError: two agents with one name, or no agent.
    """

    def __init__(self, cores: list[AgentCore]):
        if not cores:
            raise ValueError("a host needs at least one agent")
        names = [c.name for c in cores]
        if len(set(names)) != len(names):
            twice = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"agent names: each once, got {', '.join(twice)} twice")
        self.cores = list(cores)
        #: Laws, flights and guards by tube, for all its agents (``AgentCore.set_tube``).
        self.laws: dict = {}
        for core in self.cores:
            core.join(self.laws)
        self._share()

    def _share(self) -> None:
        """One tracker for the agents with the same tracker settings."""
        shared: dict = {}
        for core in self.cores:
            tracker = shared.setdefault(core.tracker_settings(), core.tracker)
            core.tracker = tracker
        #: The cores of each shared tracker.
        self.sharing = [[c for c in self.cores if c.tracker is t] for t in shared.values()]

    def reset_flight(self) -> None:
        """Every agent's flight starts now (``AgentCore.reset_flight``), with new trackers."""
        for core in self.cores:
            core.reset_flight()
            core.tracker = core.make_tracker()
        self._share()

    def __len__(self) -> int:
        return len(self.cores)

    def on_pose_frame(self, positions, frame_id: str, age: float, received: float) -> None:
        """One anonymous frame of every agent's position ``(K, 2)`` [m] (see
        ``AgentCore.on_pose_frame``), tracked once per tracker."""
        for cores in self.sharing:
            observe_frame(cores, positions, frame_id, age, received)

    def on_neighbour_pose(self, key: str, position, frame_id: str, age: float,
                          received: float) -> None:
        """One body's position from its own topic ``key`` (see
        ``AgentCore.on_neighbour_pose``), tracked once per tracker."""
        for cores in self.sharing:
            observe_keyed(cores, key, position, frame_id, age, received)

    def reject(self, reason: str, now: float) -> None:
        """An input of the whole host could not be used: every agent reports it."""
        for core in self.cores:
            core.reject(reason, now)

    def step(self, now: float, which=None) -> list[Step]:
        """The Steps of the agents ``which`` (indices; default all) at ``now`` [s]: one
        instant, or one per agent stepped (the batch simulator's, between deliveries)."""
        cores = self.cores if which is None else [self.cores[k] for k in which]
        return step_cores(cores, now)
