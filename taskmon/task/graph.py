"""The expected order of a task's actions as a directed graph (networkx)."""

from __future__ import annotations

import networkx as nx

from taskmon.task.model import TaskModel


def action_graph(task: TaskModel) -> nx.DiGraph:
    """Directed graph over action names; sequential order when no edges are given."""
    graph = nx.DiGraph()
    names = [a.name for a in task.actions]
    graph.add_nodes_from(names)
    if task.action_graph.edges:
        graph.add_edges_from(task.action_graph.edges)
    else:
        graph.add_edges_from(zip(names, names[1:]))
    return graph


def start_actions(task: TaskModel) -> list[str]:
    return list(task.action_graph.start) or [task.actions[0].name]


def end_actions(task: TaskModel) -> list[str]:
    if task.action_graph.end:
        return list(task.action_graph.end)
    graph = action_graph(task)
    sinks = [n for n in graph.nodes if graph.out_degree(n) == 0]
    return sinks or [task.actions[-1].name]


def unreachable_actions(task: TaskModel) -> list[str]:
    """Actions that no path from a start action reaches."""
    graph = action_graph(task)
    reached: set[str] = set()
    for start in start_actions(task):
        if start in graph:
            reached |= {start} | nx.descendants(graph, start)
    return [a.name for a in task.actions if a.name not in reached]


def order_violations(task: TaskModel, observed: list[str]) -> list[tuple[int, str, str]]:
    """Transitions in an observed action sequence that the graph does not allow.

    Returns (position in ``observed``, previous action, next action) for each
    disallowed step, and (0, "", first) when the first action is not a start.
    Repeated entries of the same action (one action spanning many frames)
    should be collapsed by the caller.
    """
    graph = action_graph(task)
    bad: list[tuple[int, str, str]] = []
    if observed and observed[0] not in start_actions(task):
        bad.append((0, "", observed[0]))
    for i, (prev, nxt) in enumerate(zip(observed, observed[1:]), start=1):
        if prev != nxt and not graph.has_edge(prev, nxt):
            bad.append((i, prev, nxt))
    return bad
