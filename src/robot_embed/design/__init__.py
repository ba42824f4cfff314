"""Robot design search: the arm that reaches a task's poses, judged by exact IK."""

from robot_embed.design.search import METHODS, SearchResult, Task, search
from robot_embed.design.space import Design, decode, size

__all__ = ["METHODS", "Design", "SearchResult", "Task", "decode", "search", "size"]
